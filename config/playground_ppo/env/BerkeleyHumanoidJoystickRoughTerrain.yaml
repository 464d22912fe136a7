# @package _global_
env:
  name: BerkeleyHumanoidJoystickRoughTerrain
