# RMAPPO baselines (thesis Table 3.1): MAPPO with MLP networks (model=mlp, info_mode=local|global).
defaults:
  - MAPPOConfig
  - _self_

name: rmappo
