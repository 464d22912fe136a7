# @package _global_
env:
  name: PandaPickCube
