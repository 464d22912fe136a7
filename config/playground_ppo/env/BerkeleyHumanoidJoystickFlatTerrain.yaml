# @package _global_
env:
  name: BerkeleyHumanoidJoystickFlatTerrain
