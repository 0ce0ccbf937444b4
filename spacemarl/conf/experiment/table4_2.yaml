# @package _global_
# Thesis Table 4.2: the asynchronous methods on Cooperative Navigation (SPEC 7) with N = 3, 5, 7, 10
# agents (the arena side grows with sqrt(N / 3)). Methods: spacemarl/report/tables.py TABLE4_2_METHODS;
# each baseline adds itself there and to `method` below.
#   python -m spacemarl.run +experiment=table4_2 budget=quick
#   one cell: python -m spacemarl.run +experiment=table4_2 budget=thesis method=asynccomarl env.n_agents=3
defaults:
  - table3_base
  - /method: asynccomarl
  - override /env: async_satellite

experiment: table4_2

hydra:
  sweeper:
    params:
      method: gcs,asyncmappo,maac,transfqmix,cacom,dgn,asynccomarl
      env.n_agents: 3,5,7,10
