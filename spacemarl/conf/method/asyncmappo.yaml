# @package _global_
# method=asyncmappo: asyncMAPPO (Yu et al. 2023): AsyncCoMARL without the graph transformer (SPEC 7,
# issue 13): MLP actor on the agent's observation, centralised MLP critic on every agent's observation,
# at decision times. Observation: info_mode=global (MPE Cooperative Navigation's observation holds the
# other agents' and the landmarks' relative positions). Table B.1: feature normalisation on.
defaults:
  - override /algorithm: asyncmappo
  - override /model: mlp
  - override /info_mode: global

model:
  feature_normalization: true
pretrain_dynamics: ""
