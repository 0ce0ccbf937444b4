# @package _global_
# method=dgn: DGN with local observations and its sensing neighbourhood (thesis Table 3.1: local
# information, neighbourhood communication). The neighbourhood is the entity graph's agent-agent
# edges, hence info_mode=graph (DGN reads only the local observation and those edges).
# pytorch_DGN's network: hidden 128, no recurrence (Surviving/config.py, DGN.py).
defaults:
  - override /algorithm: dgn
  - override /model: mlp
  - override /info_mode: graph

model:
  hidden: 128
  recurrent: false
pretrain_dynamics: ""
