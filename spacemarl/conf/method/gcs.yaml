# @package _global_
# method=gcs: GCS (Ruan et al. 2022) on asyncMAPPO's settings (Table B.1, as method=asyncmappo): MLP actor
# on the agent's observation (info_mode=global: MPE Cooperative Navigation's observation, the GCS code's
# simple_spread), centralised MLP critic, feature normalisation on; the graph generator and the parents'
# actions on top (algorithm=gcs, Table B.2).
defaults:
  - override /algorithm: gcs
  - override /model: mlp
  - override /info_mode: global

model:
  feature_normalization: true
pretrain_dynamics: ""
