# @package _global_
env:
  name: FishSwim
