# asyncMAPPO (Yu et al. 2023; thesis chapter 4 baseline, SPEC 7): MAPPO over each agent's own decision
# times with the async env's masks (the storage of AsyncCoMARL), MLP networks. Hyperparameters: MAPPOConfig
# (SPEC 5), which thesis Table B.1 matches (chunk 10, grad clip 10, lambda 0.95, gamma 0.99, Huber 10,
# Adam eps 1e-5, orthogonal init); B.1's feature normalisation is model.feature_normalization, set by
# +method=asyncmappo. B.1's buffer length 125: one episode per iteration, in recurrent chunks of 25
# steps (B.1: 10, which does not divide 125), as AsyncCoMARL.
defaults:
  - MAPPOConfig
  - _self_

name: asyncmappo
episodes_per_iteration: 1
chunk_length: 25
