# @package _global_
env:
  name: FingerTurnEasy
