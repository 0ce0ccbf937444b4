# @package _global_
# Thesis Figure 3.3: learning curves on cw rendezvous (3 agents, 3 obstacles) of SpaceMARL from
# scratch, SpaceMARL with transfer from ground (offset by its ground steps, as in the thesis),
# Global RMAPPO, Local RMAPPO, VDN, RMADDPG and DGN; `methods=all` adds QMIX and MATD3, which the
# thesis tried and left out as poor (line 310). The method sets: FIG3_3_METHODS in spacemarl/config.py.
# The report plots train/reward and train/success_rate of metrics.csv against env steps, mean ± std
# over seeds, and prints each method's final evaluation.
#   python -m spacemarl.run +experiment=fig3_3 budget=quick [methods=all]
defaults:
  - table3_base
  - /method: spacemarl

experiment: fig3_3
env:
  n_agents: 3
  n_obstacles: 3

hydra:
  sweeper:
    params:
      method: ${spacemarl_fig3_3_methods:${methods}}
