# @package _global_
# method=asynccomarl (thesis chapter 4, SPEC 7): learning at each agent's own decision times, one actor
# per agent (thesis 577) on [own observation, own graph-transformer embedding], a centralised critic on
# the masked mean pool X_agg and the agent's own observation. model.critic_uses_action=true feeds the
# agent's action to V as the thesis does (575; it biases PPO's gradient, so it is off by default).
defaults:
  - override /algorithm: asynccomarl
  - override /model: graph
  - override /info_mode: graph

model:
  actor_sharing: individual
  critic_own_observation: true
pretrain_dynamics: ""
