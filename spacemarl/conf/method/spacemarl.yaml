# @package _global_
# method=spacemarl: algorithm, model, information mode and ground pre-training of one thesis learner.
defaults:
  - override /algorithm: spacemarl
  - override /model: graph
  - override /info_mode: graph

pretrain_dynamics: ""
