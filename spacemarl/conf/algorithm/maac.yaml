# MAAC, Actor-Attention-Critic (Iqbal & Sha 2019; thesis chapter 4 baseline): per-group soft actor-critic
# with an attention critic over the other agents. Every hyperparameter and the source of its default
# (shariqiqbal2810/MAAC main.py, algorithms/attention_sac.py, utils/critics.py): MAACConfig in
# spacemarl/algorithms/maac.py. Needs model=mlp with model.recurrent=false (method=maac sets it, and
# MAAC's hidden size 128).
defaults:
  - MAACConfig
  - _self_

name: maac
