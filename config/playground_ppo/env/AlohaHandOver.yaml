# @package _global_
env:
  name: AlohaHandOver
