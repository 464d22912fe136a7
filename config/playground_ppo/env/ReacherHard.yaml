# @package _global_
env:
  name: ReacherHard
