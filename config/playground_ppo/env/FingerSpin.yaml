# @package _global_
env:
  name: FingerSpin
