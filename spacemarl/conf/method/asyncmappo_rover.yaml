# @package _global_
# method=asyncmappo_rover: asyncMAPPO on Rover-Tower (Table 4.3): the agents' own SPEC 7 observations
# (info_mode=local: Rover-Tower's MPE observation is the agent's own) in one group of rovers and towers,
# so that its centralised critic sees every agent's observation (MAPPO's global state).
defaults:
  - asyncmappo
  - override /info_mode: local
  - _self_

env:
  groups: single
