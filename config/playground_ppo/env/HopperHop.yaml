# @package _global_
env:
  name: HopperHop
