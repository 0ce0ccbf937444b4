# @package _global_
# method=asynccomarl_marl: thesis Table 4.4's "MARL" variant (SPEC 7): AsyncCoMARL (method=asynccomarl)
# with the graph transformer replaced by an MLP on the mean of the active neighbours' node features,
# same masks, same actors and critic.
defaults:
  - override /algorithm: asynccomarl
  - override /model: graph
  - override /info_mode: graph

model:
  actor_sharing: individual
  critic_own_observation: true
  graph_encoder: mean
pretrain_dynamics: ""
