# @package _global_
defaults:
  - /alg: dm_control

env:
  name: WalkerRun
  impl: warp  # faster end to end: 127,099 vs 108,610 env steps/s training PQN, 2 seeds (H100); raw random-action stepping is slower (132,506 vs 160,593); 5e7 steps: 881.6 vs 883.1 (H200; README)
