# TransfQMix (Gallici et al. 2023; thesis Table 4.2 baseline): transformer agents over entity tokens with
# a recurrent hidden token, a monotonic transformer mixer, TD(lambda = 0.6) targets. Every hyperparameter
# and the source of its default: TransfQMixConfig in spacemarl/algorithms/transfqmix.py
# (mttga/pymarl_transformers src/config/algs/transf_qmix.yaml; OffPolicyConfig where it is silent).
defaults:
  - TransfQMixConfig
  - _self_

name: transfqmix
