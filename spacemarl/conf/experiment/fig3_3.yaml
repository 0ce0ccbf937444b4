# @package _global_
# Thesis Figure 3.3: learning curves on cw rendezvous (3 agents, 3 obstacles) of SpaceMARL from
# scratch, SpaceMARL with transfer from ground (offset by its ground steps, as in the thesis),
# Global RMAPPO and Local RMAPPO (other baselines join when they exist: add a `method`).
# The report plots train/reward and train/success_rate of metrics.csv, mean ± std over seeds.
#   python -m spacemarl.run +experiment=fig3_3 budget=quick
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
      method: spacemarl,spacemarl_transfer,rmappo_global,rmappo_local
