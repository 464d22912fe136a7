# @package _global_
env:
  name: AlohaSinglePegInsertion
