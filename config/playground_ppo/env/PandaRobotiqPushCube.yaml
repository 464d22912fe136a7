# @package _global_
env:
  name: PandaRobotiqPushCube
