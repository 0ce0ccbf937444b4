# @package _global_
# method=maac: Actor-Attention-Critic on Cooperative Navigation (Table 4.2) with MPE's observation
# (info_mode=global: the other agents' and the landmarks' relative positions, as method=asyncmappo);
# its critic's attention sees the other agents' observations and actions. MAAC's networks: MLPs of
# hidden size 128 (main.py --pol_hidden_dim, --critic_hidden_dim), no recurrence. On Rover-Tower:
# method=maac_rover.
defaults:
  - override /algorithm: maac
  - override /model: mlp
  - override /info_mode: global

model:
  hidden: 128
  recurrent: false
pretrain_dynamics: ""
