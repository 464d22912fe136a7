# @package _global_
env:
  name: CartpoleSwingup
