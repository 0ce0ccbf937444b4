# @package _global_
# method=qmix: algorithm, model, information mode and ground pre-training of one thesis learner
# (global information, complete communication: thesis Table 3.1 and line 310).
defaults:
  - override /algorithm: qmix
  - override /model: mlp
  - override /info_mode: global

pretrain_dynamics: ""
