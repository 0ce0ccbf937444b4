# AsyncCoMARL (thesis chapter 4, SPEC 7): MAPPO that learns from each agent's own decisions (the env's
# active/valid masks: storage, GAE and losses at decision times), with the graph-transformer model.
# The networks (individual actors, critic on [X_agg, own observation]) come with +method=asynccomarl.
# Hyperparameters: MAPPOConfig (SPEC 5; thesis Table B.1 agrees: chunk 10, clip 10, lambda 0.95,
# gamma 0.99, Huber 10, Adam eps 1e-5), except: Table B.1's buffer length 125 is one 125-step episode
# per iteration (an update every num_envs x 125 env steps), which chunks of 10 cannot divide, so the
# recurrent chunks are 25 steps (B.1: 10).
defaults:
  - MAPPOConfig
  - _self_

name: asynccomarl
episodes_per_iteration: 1
chunk_length: 25
