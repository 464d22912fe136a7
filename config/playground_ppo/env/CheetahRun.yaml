# @package _global_
env:
  name: CheetahRun
  impl: warp  # measured on an H200: 1.60M vs 0.85M raw env steps/s at 1024 envs (README)
