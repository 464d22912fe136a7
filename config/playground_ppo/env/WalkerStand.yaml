# @package _global_
env:
  name: WalkerStand
