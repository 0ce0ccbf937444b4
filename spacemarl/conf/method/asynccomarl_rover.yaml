# @package _global_
# method=asynccomarl_rover: AsyncCoMARL on Rover-Tower (Table 4.3). One network for rovers and towers
# (thesis 714: "a singular network to represent both"): one group of the 2n agents in one block layout
# and a shared actor; the graph is the pair channel (an edge from the partner when both act).
defaults:
  - asynccomarl
  - _self_

env:
  groups: single
model:
  actor_sharing: shared
