env: Breakout-v5
env_kwargs:
  episodic_life: true
  reward_clip: true
  repeat_action_probability: 0.0
  frame_skip: 4
  noop_max: 30
  stack_num: 4
  img_height: 84
  img_width: 84
  gray_scale: true
  max_episode_steps: null
alg:
  total_timesteps: 10000000
  num_envs: 128
  num_steps: 32
  num_epochs: 2
  num_minibatches: 32
  lr: 0.00025
  lr_linear_decay: true
  max_grad_norm: 10.0
  gamma: 0.99
  lam: 0.65
  eps_start: 1.0
  eps_finish: 0.001
  eps_decay: 0.1
  mlp_hidden:
  - 256
  - 256
seed: 0
num_seeds: 1
num_logs: 40
env_threads: 14
env_backend: envpool
env_interface: auto
matmul_precision: default
mode: train
run_dir: /work/main/runs/a/Breakout
resume: false
checkpoint_every: 1
eval:
  episodes: 30
  epsilon: 0.0
wandb:
  mode: disabled
  project: purejaxql
  entity: null
