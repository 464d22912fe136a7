# @package _global_
env:
  name: AcrobotSwingupSparse
