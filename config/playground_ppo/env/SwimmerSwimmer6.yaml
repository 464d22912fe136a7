# @package _global_
env:
  name: SwimmerSwimmer6
