# @package _global_
env:
  name: CartpoleSwingupSparse
