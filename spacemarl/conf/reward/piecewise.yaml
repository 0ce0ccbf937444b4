# @package _global_
# Thesis Table 4.5 reward structure "piecewise" (SPEC 7): goal term piecewise, shared over S(t) = every agent.
env:
  reward_variant: piecewise
  share: team
