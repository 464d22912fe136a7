env: SpaceInvaders-MinAtar
seed: 0
num_seeds: 2
matmul_precision: default
num_evals: 20
mode: train
run_dir: runs/pqn_minatar/${env}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}
resume: false
checkpoint_every: 1
eval:
  episodes: 100
parallel:
  mode: data
  num_devices: null
  distributed: false
  coordinator_address: null
  num_processes: null
  process_id: null
wandb:
  mode: disabled
  project: purejaxql
  entity: null
alg:
  total_timesteps: 10000000
  num_envs: 128
  num_steps: 32
  num_epochs: 2
  num_minibatches: 32
  conv_filters: 16
  conv_kernel: 3
  hidden: 128
  lr: 0.0005
  lr_end: 0.0
  max_grad_norm: 10.0
  gamma: 0.99
  lam: 0.65
  eps_start: 1.0
  eps_end: 0.05
  eps_decay_fraction: 0.1
  truncation: bootstrap
  num_eval_envs: 128
