# AsyncCoMARL (thesis chapter 4, SPEC 7): MAPPO that learns from each agent's own decisions (the env's
# active/valid masks: storage, GAE and losses at decision times), with the graph-transformer model.
# The networks (individual actors, critic on [X_agg, own observation]) come with +method=asynccomarl.
# Hyperparameters: MAPPOConfig (SPEC 5; thesis Table B.1 agrees: chunk 10, clip 10, lambda 0.95,
# gamma 0.99, Huber 10, Adam eps 1e-5). Table B.1's buffer length 125 (one 125-step episode per
# iteration) cannot be cut into chunks of 10, so an iteration keeps SPEC 5's two episodes (250 steps).
defaults:
  - MAPPOConfig
  - _self_

name: asynccomarl
