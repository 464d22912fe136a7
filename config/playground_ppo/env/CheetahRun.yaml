# @package _global_
env:
  name: CheetahRun
  impl: warp  # faster: 1.60M vs 0.85M raw env steps/s at 1024 envs (H200), 243,568 vs 230,466 end to end (H100; README)
