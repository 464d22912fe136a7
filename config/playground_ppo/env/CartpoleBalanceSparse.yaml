# @package _global_
env:
  name: CartpoleBalanceSparse
