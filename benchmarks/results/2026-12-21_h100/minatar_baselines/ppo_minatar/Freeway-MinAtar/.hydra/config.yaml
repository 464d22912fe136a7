env: Freeway-MinAtar
seed: 0
num_seeds: 2
matmul_precision: default
num_evals: 20
wandb:
  mode: disabled
  project: purejaxql
  entity: null
alg:
  total_timesteps: 10000000
  num_envs: 64
  num_steps: 128
  num_epochs: 4
  num_minibatches: 8
  torso: mlp
  hidden:
  - 64
  - 64
  conv_filters: 16
  conv_kernel: 3
  lr: 0.005
  anneal_lr: true
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  truncation: bootstrap
  eval_policy: sample
  num_eval_envs: 128
