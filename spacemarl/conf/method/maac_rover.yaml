# @package _global_
# method=maac_rover: MAAC on Rover-Tower (Table 4.3): each agent's own SPEC 7 observation (Rover-Tower's
# MPE observation) and one network per class (env.groups=classes: rovers, towers; thesis 714).
defaults:
  - maac
  - override /info_mode: local
  - _self_

env:
  groups: classes
