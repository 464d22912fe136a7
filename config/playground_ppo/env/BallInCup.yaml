# @package _global_
env:
  name: BallInCup
