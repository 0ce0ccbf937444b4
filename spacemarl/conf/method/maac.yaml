# @package _global_
# method=maac: Actor-Attention-Critic with each agent's own observation (info_mode=local); its critic's
# attention sees the other agents' observations and actions. MAAC's networks: MLPs of hidden size 128
# (main.py --pol_hidden_dim, --critic_hidden_dim), no recurrence.
defaults:
  - override /algorithm: maac
  - override /model: mlp
  - override /info_mode: local

model:
  hidden: 128
  recurrent: false
pretrain_dynamics: ""
