# @package _global_
# method=rmappo_local: algorithm, model, information mode and ground pre-training of one thesis learner.
defaults:
  - override /algorithm: rmappo
  - override /model: mlp
  - override /info_mode: local

pretrain_dynamics: ""
