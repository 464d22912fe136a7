# @package _global_
env:
  name: HumanoidStand
