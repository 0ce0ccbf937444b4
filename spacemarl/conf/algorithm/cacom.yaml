# CACOM (Li and Zhang 2024; thesis chapter 4 baseline, Table 4.2): two-stage context-aware
# communication (a broadcast request, attention-personalised replies), a learned gate that prunes
# links, LSQ-quantised messages, GRU agents, QMIX's mixer. Every hyperparameter and the source of its
# default (thesis Table B.3; LXXXXR/CACOM src/config): CACOMConfig in spacemarl/algorithms/cacom.py
# and OffPolicyConfig in spacemarl/training/offpolicy.py. Needs model=mlp (model.hidden = the GRU
# size, Table B.3 hidden layer size 64) and one agent group.
defaults:
  - CACOMConfig
  - _self_

name: cacom
