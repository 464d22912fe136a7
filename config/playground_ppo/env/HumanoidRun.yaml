# @package _global_
env:
  name: HumanoidRun
