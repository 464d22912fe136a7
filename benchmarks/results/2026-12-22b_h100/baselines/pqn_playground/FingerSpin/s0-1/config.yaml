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
mode: train
run_dir: /work/main/runs/a/baselines/pqn_playground/FingerSpin/s0-1
resume: false
checkpoint_every: 1
checkpoint_envs: true
eval:
  episodes: 100
video:
  seed: null
  frames: null
  width: 640
  height: 480
  camera: null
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
  total_timesteps: 50000000
  num_envs: 1024
  num_steps: 32
  num_epochs: 4
  num_minibatches: 32
  actor_hidden:
  - 512
  - 256
  - 128
  critic_hidden:
  - 1024
  - 512
  - 256
  num_critics: 2
  normalize_obs: true
  normalize_reward: false
  lr_start: 0.0001
  lr_end: 5.0e-07
  max_grad_norm: 1.0
  gamma: 0.995
  lam: 0.7
  sigma_start: 1.0
  sigma_end: 0.15
  sigma_decay_fraction: 1.0
  penalty_tau: 0.15
  penalty_beta: 10.0
  bootstrap: greedy
  truncation: bootstrap
  action_low: -1.0
  action_high: 1.0
  num_eval_envs: 128
