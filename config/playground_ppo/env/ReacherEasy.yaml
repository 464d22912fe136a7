# @package _global_
env:
  name: ReacherEasy
