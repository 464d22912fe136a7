# @package _global_
env:
  name: PandaPickCubeOrientation
