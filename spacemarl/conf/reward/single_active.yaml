# @package _global_
# Thesis Table 4.5 reward structure "single_active" (SPEC 7): goal term single, shared over S(t) = the agents acting at t.
env:
  reward_variant: single
  share: active
