# @package _global_
defaults:
  - /alg: manipulation

env:
  name: PandaPickCube

alg:  # per-task values published by the authors
  gamma: 0.95
  lam: 0.5
