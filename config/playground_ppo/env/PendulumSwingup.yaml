# @package _global_
env:
  name: PendulumSwingup
