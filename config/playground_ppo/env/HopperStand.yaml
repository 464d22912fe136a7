# @package _global_
env:
  name: HopperStand
