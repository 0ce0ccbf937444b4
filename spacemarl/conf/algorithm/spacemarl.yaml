# SpaceMARL (thesis chapter 3): MAPPO with the graph-transformer model (model=graph, info_mode=graph).
defaults:
  - MAPPOConfig
  - _self_

name: spacemarl
