# @package _global_
# method=transfqmix: TransfQMix on the entity graph (info_mode=graph: its agents' tokens are the graph's
# entities, edge_mask the attention mask). model=mlp's settings are not read: the transformer sizes are
# algorithm.emb / heads / depth. Envs without node_features (env=rover_tower) use the observation as the
# agent's one entity token.
defaults:
  - override /algorithm: transfqmix
  - override /model: mlp
  - override /info_mode: graph

pretrain_dynamics: ""
