# @package _global_
# Thesis Table 3.6: SpaceMARL on cw rendezvous (3 agents, 3 obstacles) with observation noise
# sigma (in L = km) on the own state of one of the 3 satellites (agent 0), one model per sigma.
# The thesis's "ΔV per agent" row counts control actions: the report prints burns_per_agent
# (non-null actions per agent and episode) there and ΔV in m/s in an extra row (SPEC 6).
# eval_detail: per-agent detail (summary.json "detail": burns, distance, reward per agent).
#   python -m spacemarl.run +experiment=table3_6 budget=quick
defaults:
  - table3_base
  - /method: spacemarl

experiment: table3_6
env:
  n_agents: 3
  n_obstacles: 3
eval_detail: true

hydra:
  sweeper:
    params:
      env.noise_sigma: "[0.1],[0.2],[0.3],[0.4],[0.5],[0.6],[0.7],[0.8],[0.9],[1.0]"
