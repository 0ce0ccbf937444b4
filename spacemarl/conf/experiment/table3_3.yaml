# @package _global_
# Thesis Table 3.3: SpaceMARL with transfer from ground (budget.transfer_frames of ground first)
# on the J2-perturbed CW model (Schweighart-Sedwick) at 8 inclinations; rendezvous, 3 agents,
# 3 obstacles, 100 evaluation episodes at budget=quick|thesis.
# The report prints ΔV per agent in m/s and burns_per_agent (non-null actions per agent and
# episode) beside it: the thesis's ΔV numbers cannot be m/s of its 1 N, 30 s burns (SPEC 6).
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
