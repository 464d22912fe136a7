# @package _global_
env:
  name: G1JoystickRoughTerrain
