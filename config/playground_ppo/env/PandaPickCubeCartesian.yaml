# @package _global_
env:
  name: PandaPickCubeCartesian
