# @package _global_
env:
  name: LeapCubeReorient
