# @package _global_
defaults:
  - /alg: manipulation

env:
  name: PandaRobotiqPushCube
