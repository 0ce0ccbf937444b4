# @package _global_
# Thesis Table 4.1: AsyncCoMARL against the synchronous SpaceMARL in the asynchronous Cooperative
# Navigation env (SPEC 7: cw rendezvous, 3 agents, intervals mu_i ~ U{1..5}, 125-step episodes).
# SpaceMARL is the synchronous learner unchanged: every step of every agent is stored and trained on.
#   python -m spacemarl.run +experiment=table4_1 budget=quick
defaults:
  - table3_base
  - /method: asynccomarl
  - override /env: async_satellite

experiment: table4_1
env:
  n_agents: 3

hydra:
  sweeper:
    params:
      method: asynccomarl,spacemarl
