# @package _global_
defaults:
  - /alg: locomotion

env:
  name: T1JoystickFlatTerrain
