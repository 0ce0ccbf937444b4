# @package _global_
# method=cacom: CACOM on local observations plus the entity graph (info_mode=graph): its tokens are
# the observation's segments and the entities the agent senses (edge_mask), as the original's SMAC
# observation holds the units in sight range. Its links are every pair of live agents, pruned by the
# learned gate (LXXXXR/CACOM: every agent replies to all n_agents - 1 others), not the sensing edges.
# model=mlp's hidden (64) is the GRU size (Table B.3 hidden layer size). Observation segments (the
# original's obs_segs; Table B.3 lists its own env's): the satellite env's local observation
# [own velocity, own position, goal - position] as own state 1x4 and goal offset 1x2.
defaults:
  - override /algorithm: cacom
  - override /model: mlp
  - override /info_mode: graph

algorithm:
  obs_segments: "1x4,1x2"
pretrain_dynamics: ""
