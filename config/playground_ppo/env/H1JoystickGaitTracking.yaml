# @package _global_
env:
  name: H1JoystickGaitTracking
