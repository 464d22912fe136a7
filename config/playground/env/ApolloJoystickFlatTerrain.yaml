# @package _global_
defaults:
  - /alg: locomotion

env:
  name: ApolloJoystickFlatTerrain

alg:  # per-task values published by the authors
  gamma: 0.97
