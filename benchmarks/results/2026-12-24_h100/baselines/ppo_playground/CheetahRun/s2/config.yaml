algorithm: ppo_playground
env:
  name: CheetahRun
  impl: jax
  full_reset: false
  randomize: true
  menagerie_path: null
  overrides: {}
seed: 2
num_seeds: 1
matmul_precision: highest
run_dir: /work/main/runs/a/baselines/ppo_playground/CheetahRun/s2
ppo:
  num_timesteps: 49152000
  num_evals: 11
  num_envs: 2048
  num_eval_envs: 128
  episode_length: 1000
  action_repeat: 1
  unroll_length: 30
  batch_size: 1024
  num_minibatches: 32
  num_updates_per_batch: 16
  num_resets_per_eval: 5
  learning_rate: 0.001
  entropy_cost: 0.01
  discounting: 0.995
  gae_lambda: 0.95
  clipping_epsilon: 0.3
  reward_scaling: 10.0
  normalize_observations: true
  max_grad_norm: null
  vf_loss_coefficient: 0.5
  normalize_advantage: true
  bootstrap_on_timeout: false
  deterministic_eval: false
  max_devices_per_host: null
  network_factory:
    policy_hidden_layer_sizes:
    - 32
    - 32
    - 32
    - 32
    value_hidden_layer_sizes:
    - 256
    - 256
    - 256
    - 256
    - 256
    policy_obs_key: state
    value_obs_key: state
wandb:
  mode: disabled
  project: purejaxql
  entity: null
ppo_source: mujoco_playground.config.dm_control_suite_params.brax_ppo_config('CheetahRun')
ppo_overridden:
- num_timesteps
- num_evals
- num_resets_per_eval
