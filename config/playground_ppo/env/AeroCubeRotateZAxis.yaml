# @package _global_
env:
  name: AeroCubeRotateZAxis
