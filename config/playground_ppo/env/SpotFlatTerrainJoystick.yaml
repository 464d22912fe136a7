# @package _global_
env:
  name: SpotFlatTerrainJoystick
