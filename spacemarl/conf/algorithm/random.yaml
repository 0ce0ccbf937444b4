# Uniform random actions; evaluated, never trained.
defaults:
  - RandomConfig
  - _self_

name: random
