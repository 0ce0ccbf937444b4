# @package _global_
# method=transfqmix_rover: TransfQMix on Rover-Tower (Table 4.3) with AsyncCoMARL's information: one group
# of rovers and towers (one network, block-layout observations) whose entity tokens are the pair graph's
# nodes (the partner, when both act; SPEC 7 is silent on TransfQMix's tokens in this env).
defaults:
  - transfqmix
  - _self_

env:
  groups: single
