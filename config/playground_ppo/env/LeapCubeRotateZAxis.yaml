# @package _global_
env:
  name: LeapCubeRotateZAxis
