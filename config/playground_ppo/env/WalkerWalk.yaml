# @package _global_
env:
  name: WalkerWalk
