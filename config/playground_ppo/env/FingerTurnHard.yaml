# @package _global_
env:
  name: FingerTurnHard
