# @package _global_
# Thesis Table 4.5 reward structure "single" (SPEC 7): goal term single, shared over S(t) = every agent.
env:
  reward_variant: single
  share: team
