# @package _global_
env:
  name: SpotJoystickGaitTracking
