# @package _global_
env:
  name: PandaOpenCabinet
