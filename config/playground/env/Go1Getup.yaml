# @package _global_
defaults:
  - /alg: locomotion

env:
  name: Go1Getup
