# @package _global_
env:
  name: Go1JoystickFlatTerrain
