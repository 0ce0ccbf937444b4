# @package _global_
# Thesis Table 3.5 (value of sharing goals): SpaceMARL from scratch on cw with 2 satellites whose
# straight start-to-goal paths have equal length and cross midway (env.scenario=crossing,
# spacemarl/envs/tasks/rendezvous.py; trained and evaluated on that scenario family, no obstacles).
# Goal sharing on and off; both are evaluated on the same fixed, seeded set of
# budget.eval_episodes (100 at quick|thesis) scenarios (eval_seed), one row per scenario in
# eval_episodes.json, from which the report computes the four improvement metrics of
# equations 3.11-3.12, pairing the hidden and the sharing run of each seed.
# Its ΔV column compares counts of non-null actions; the report prints each run's
# burns_per_agent (non-null actions per agent and episode) beside it (SPEC 6).
#   python -m spacemarl.run +experiment=table3_5 budget=quick
defaults:
  - table3_base
  - /method: spacemarl

experiment: table3_5
env:
  n_agents: 2
  n_obstacles: 0
  scenario: crossing
eval_detail: true

hydra:
  sweeper:
    params:
      env.goal_sharing: true,false
