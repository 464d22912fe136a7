# @package _global_
env:
  name: HumanoidWalk
