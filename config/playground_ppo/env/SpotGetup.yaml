# @package _global_
env:
  name: SpotGetup
