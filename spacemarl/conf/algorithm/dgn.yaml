# DGN (Jiang et al. 2020; thesis chapter 3 baseline): relation layers over each agent's sensing
# neighbourhood, a shared Q-network, DQN targets. Hyperparameters and the source of each default:
# DGNConfig in spacemarl/algorithms/dgn.py (pytorch_DGN) and OffPolicyConfig in
# spacemarl/training/offpolicy.py (thesis Table A.2). Needs info_mode=graph, model=mlp with
# model.recurrent=false (method=dgn sets them, and pytorch_DGN's hidden size 128).
defaults:
  - DGNConfig
  - _self_

name: dgn
