# MATD3 (thesis chapter 3 baseline): RMADDPG with twin centralised critics (min target), target policy
# smoothing (Gumbel-softmax target actions) and a delayed actor (every 2 critic steps). Every
# hyperparameter and the source of its default: MADDPGConfig / OffPolicyConfig in
# spacemarl/algorithms/maddpg.py and spacemarl/training/offpolicy.py (thesis Table A.2;
# marlbenchmark/off-policy where A.2 is silent).
defaults:
  - MADDPGConfig
  - _self_

name: matd3
