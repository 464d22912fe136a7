# @package _global_
env:
  name: BarkourJoystick
