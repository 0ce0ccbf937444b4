# @package _global_
# method=rmappo_global: algorithm, model, information mode and ground pre-training of one thesis learner.
defaults:
  - override /algorithm: rmappo
  - override /model: mlp
  - override /info_mode: global

pretrain_dynamics: ""
