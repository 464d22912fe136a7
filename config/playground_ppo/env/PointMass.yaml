# @package _global_
env:
  name: PointMass
