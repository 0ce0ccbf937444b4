# @package _global_
# Thesis Table 4.5: AsyncCoMARL under the four reward structures of SPEC 7 (conf/reward/*.yaml), n = 3.
#   python -m spacemarl.run +experiment=table4_5 budget=quick
defaults:
  - table3_base
  - /method: asynccomarl
  - /reward: single_active
  - override /env: async_satellite

experiment: table4_5
env:
  n_agents: 3

hydra:
  sweeper:
    params:
      reward: repeated,piecewise,single,single_active
