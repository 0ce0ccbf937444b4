# @package _global_
# Thesis Table 3.7 (heterogeneous agents): one noisy satellite of 3 (agent 0, sigma 1, 0.5, 0.1),
# typed in the entity graph as `noise_agent` (env.noise_agent_type=true, "Different Entity
# Types") or as an ordinary satellite (false, "Same Entity Types"); cw rendezvous, 3 obstacles.
# eval_detail: metrics per class (clean vs noisy): distance travelled, success, connectivity.
#   python -m spacemarl.run +experiment=table3_7 budget=quick
defaults:
  - table3_base
  - /method: spacemarl

experiment: table3_7
env:
  n_agents: 3
  n_obstacles: 3
eval_detail: true

hydra:
  sweeper:
    params:
      env.noise_agent_type: true,false
      env.noise_sigma: "[1.0],[0.5],[0.1]"
