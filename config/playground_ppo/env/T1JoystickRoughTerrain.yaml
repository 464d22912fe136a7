# @package _global_
env:
  name: T1JoystickRoughTerrain
