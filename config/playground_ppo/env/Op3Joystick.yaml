# @package _global_
env:
  name: Op3Joystick
