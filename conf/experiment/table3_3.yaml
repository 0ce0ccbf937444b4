# @package _global_
# Thesis Table 3.3: SpaceMARL with transfer from ground (budget.transfer_frames of ground first)
# on the J2-perturbed CW model (Schweighart-Sedwick) at 8 inclinations; rendezvous, 3 agents,
# 3 obstacles, 100 evaluation episodes at budget=quick|thesis.
#   python -m spacemarl.run +experiment=table3_3 budget=quick
defaults:
  - table3_base
  - /method: spacemarl_transfer
  - override /env: cw_j2

experiment: table3_3
env:
  n_agents: 3
  n_obstacles: 3

hydra:
  sweeper:
    params:
      env.inclination_deg: 0,28,45,54,63,72,81,90
