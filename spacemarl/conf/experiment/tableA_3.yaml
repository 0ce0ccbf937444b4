# @package _global_
# Thesis Table A.3: two noisy satellites with different sigma (sigma1 = 0.5 < sigma2 = 1.0 km;
# the thesis gives no values, only "above the minimum threshold"), typed as ordinary satellites.
# Two satellites: the thesis's episode success (4 %) is about the product of its per-satellite
# rates (37 % x 10 %), which fits a team of two. cw rendezvous, 3 obstacles.
# "Control Action per Episode" is each satellite's burn count; the report adds the team's
# burns_per_agent (SPEC 6).
# Change the pair with env.noise_sigma=[0.3,0.8] (or sweep it: env.noise_sigma="[0.3,0.8],[0.5,1.0]").
#   python -m spacemarl.run +experiment=tableA_3 budget=quick
defaults:
  - table3_base
  - /method: spacemarl

experiment: tableA_3
env:
  n_agents: 2
  n_obstacles: 3
  noise_sigma: [0.5, 1.0]
eval_detail: true
