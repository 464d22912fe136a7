# @package _global_
defaults:
  - /alg: dm_control

env:
  name: SwimmerSwimmer6
