# @package _global_
# Thesis Table 4.5 reward structure "repeated" (SPEC 7): goal term repeated, shared over S(t) = every agent.
env:
  reward_variant: repeated
  share: team
