# @package _global_
# Thesis Table 3.2 (scalability): SpaceMARL trained on cw rendezvous with n in {3, 5} satellites
# and 3 obstacles, each trained policy then evaluated with m in {3, 5, 10} satellites
# (summary.json "eval_n_agents"; the graph policy takes any team size).
#   python -m spacemarl.run +experiment=table3_2 budget=quick
defaults:
  - table3_base
  - /method: spacemarl

experiment: table3_2
env:
  n_obstacles: 3
eval_n_agents: [3, 5, 10]

hydra:
  sweeper:
    params:
      env.n_agents: 3,5
