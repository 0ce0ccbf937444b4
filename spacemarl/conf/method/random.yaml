# @package _global_
# method=random: algorithm, model, information mode and ground pre-training of one thesis learner.
defaults:
  - override /algorithm: random
  - override /model: graph
  - override /info_mode: graph

pretrain_dynamics: ""
