# RMADDPG (thesis chapter 3 baseline): recurrent deterministic actors (model=mlp: GRU 64, Gumbel-softmax
# exploration) and a centralised recurrent critic of every agent's observation and action. Every
# hyperparameter and the source of its default: MADDPGConfig / OffPolicyConfig in
# spacemarl/algorithms/maddpg.py and spacemarl/training/offpolicy.py (thesis Table A.2;
# marlbenchmark/off-policy where A.2 is silent).
defaults:
  - MADDPGConfig
  - _self_

name: rmaddpg
