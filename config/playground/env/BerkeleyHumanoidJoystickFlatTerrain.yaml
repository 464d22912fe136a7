# @package _global_
defaults:
  - /alg: locomotion

env:
  name: BerkeleyHumanoidJoystickFlatTerrain
