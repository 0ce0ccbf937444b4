# @package _global_
# Thesis Table 4.3: AsyncCoMARL against the best baselines of Table 4.2 on asynchronous Rover-Tower
# (SPEC 7: 4 rovers, 4 towers, intervals mu_i ~ U{1..5} for rovers and towers alike, 125-step episodes).
# Metrics f_comm (the pair channels that pass), T and S%; no collisions in this task. Methods:
# spacemarl/report/tables.py TABLE4_3_METHODS; each adds itself there and to `method` below.
#   python -m spacemarl.run +experiment=table4_3 budget=quick
#   one cell: python -m spacemarl.run +experiment=table4_3 budget=quick method=maac_rover seed=0
defaults:
  - table3_base
  - /method: asynccomarl_rover
  - override /env: rover_tower
  - override /task: null

experiment: table4_3
env:
  mode: async

hydra:
  sweeper:
    params:
      method: maac_rover,asyncmappo_rover,transfqmix_rover,asynccomarl_rover
