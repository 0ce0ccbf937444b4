# QMIX (thesis chapter 3 baseline): recurrent agent Q-networks (model=mlp: GRU 64) through a
# monotonic hypernetwork mixer. Every hyperparameter and the source of its default:
# ValueDecompositionConfig / OffPolicyConfig in spacemarl/algorithms/value_decomposition.py and
# spacemarl/training/offpolicy.py (thesis Table A.2; marlbenchmark/off-policy where A.2 is silent).
defaults:
  - ValueDecompositionConfig
  - _self_

name: qmix
