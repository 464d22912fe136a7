# @package _global_
env:
  name: CartpoleBalance
