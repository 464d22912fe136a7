# @package _global_
env:
  name: WalkerRun
