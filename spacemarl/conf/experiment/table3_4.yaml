# @package _global_
# Thesis Table 3.4: rendezvous (3 agents, 3 obstacles), cluster formation (4, 1) and trailing
# formation (3, 2) on cw, each learned by Global RMAPPO, Local RMAPPO and SpaceMARL.
# `setup` and `method` are config groups (spacemarl/config.py: SETUPS, METHODS).
# The report prints ΔV per agent in m/s and burns_per_agent (non-null actions per agent and
# episode) beside it: the thesis's ΔV numbers cannot be m/s of its 1 N, 30 s burns (SPEC 6).
#   python -m spacemarl.run +experiment=table3_4 budget=quick
defaults:
  - table3_base
  - /setup: rendezvous
  - /method: spacemarl

experiment: table3_4

hydra:
  sweeper:
    params:
      setup: rendezvous,cluster,trailing
      method: rmappo_global,rmappo_local,spacemarl
