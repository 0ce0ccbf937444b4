# @package _global_
# Thesis Table 4.4: AsyncCoMARL against the "MARL" variant without the graph transformer (SPEC 7: an
# MLP on the mean of the active neighbours' node features), n = 10, at most k = 2, 3, 5 agents acting
# at a step (max_active); reported as percent improvement in #col and S%.
#   python -m spacemarl.run +experiment=table4_4 budget=quick
defaults:
  - table3_base
  - /method: asynccomarl
  - override /env: async_satellite

experiment: table4_4
env:
  n_agents: 10

hydra:
  sweeper:
    params:
      method: asynccomarl,asynccomarl_marl
      env.max_active: 2,3,5
