# @package _global_
env:
  name: AcrobotSwingup
