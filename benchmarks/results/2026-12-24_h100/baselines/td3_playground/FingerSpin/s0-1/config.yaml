algorithm: td3_playground
env:
  name: FingerSpin
  impl: jax
  full_reset: false
  randomize: true
  menagerie_path: null
  actor_obs_key: state
  critic_obs_key: privileged_state
  overrides: {}
seed: 0
num_seeds: 2
matmul_precision: highest
num_evals: 20
wandb:
  mode: disabled
  project: purejaxql
  entity: null
alg:
  total_timesteps: 49152000
  num_envs: 1024
  num_eval_envs: 128
  buffer_size: 10240
  batch_size: 32768
  num_updates: 2
  policy_frequency: 2
  learning_starts: 10
  n_steps: 3
  gamma: 0.97
  tau: 0.1
  policy_noise: 0.1
  noise_clip: 0.5
  std_min: 0.1
  std_max: 0.4
  actor_hidden:
  - 512
  - 256
  - 128
  critic_hidden:
  - 1024
  - 512
  - 256
  num_critics: 2
  clipped_double_q: true
  layer_norm: true
  compute_dtype: bfloat16
  init_scale: 0.01
  target_actor: false
  normalize_obs: true
  actor_lr: 0.0003
  critic_lr: 0.0003
  actor_lr_end: 0.0003
  critic_lr_end: 0.0003
  weight_decay: 0.1
  max_grad_norm: 0.0
  truncation: bootstrap
  action_low: -1.0
  action_high: 1.0
