# A trivial test learner (tests/training/plugin/bandit.py): hyperparameters in BanditConfig.
defaults:
  - BanditConfig
  - _self_

name: bandit
