# @package _global_
# method=cacom: CACOM on local observations plus the entity graph (info_mode=graph): its tokens are
# the observation's segments and the entities the agent senses (edge_mask), as the original's SMAC
# observation holds the units in sight range. Its links are every pair of live agents, pruned by the
# learned gate (LXXXXR/CACOM: every agent replies to all n_agents - 1 others), not the sensing edges.
# model=mlp's hidden (64) is the GRU size (Table B.3 hidden layer size).
defaults:
  - override /algorithm: cacom
  - override /model: mlp
  - override /info_mode: graph

pretrain_dynamics: ""
