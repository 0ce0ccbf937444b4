# Recurrent MAPPO (SPEC 5); the network comes from the `model` group. Hyperparameters and their
# defaults: MAPPOConfig in spacemarl/algorithms/mappo.py.
defaults:
  - MAPPOConfig
  - _self_

name: mappo
