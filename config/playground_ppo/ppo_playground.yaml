# Playground's own Brax PPO (brax.training.agents.ppo.train) on MuJoCo Playground: the baseline
# that pqn_playground.py is compared against.
#   python purejaxql/ppo_playground.py env=CheetahRun [ppo.num_timesteps=49152000] [num_seeds=3]
# `env=<Task>` picks config/playground_ppo/env/<Task>.yaml (task name and physics backend, the
# same per-task choices as config/playground/env/<Task>.yaml). Every `ppo.*` key left null takes
# Playground's tuned value for the task (mujoco_playground.config.<domain>_params.brax_ppo_config),
# or Brax's default where Playground sets none; give a value to override it. The resolved config,
# with the values actually used, is saved in the run directory.
defaults:
  - _self_
  - env: CheetahRun

algorithm: ppo_playground   # the name compare.py reports these runs under

env:
  name: ???                 # set by config/playground_ppo/env/<Task>.yaml
  impl: jax                 # physics backend: jax (pure MJX) or warp (MuJoCo Warp; falls back to jax if unavailable)
  full_reset: false         # false: a finished episode restarts from its env's cached start state (Playground's default)
  randomize: true           # use Playground's domain randomiser where the task has one (Brax applies it to eval envs too)
  menagerie_path: null      # local mujoco_menagerie checkout (locomotion and manipulation tasks)
  overrides: {}             # extra Playground env config entries, e.g. {naconmax: 200000}

seed: 0
num_seeds: 1                # seeds seed, seed+1, ... trained one after another (Brax's trainer takes one seed)
matmul_precision: highest   # float32 matmuls; 'default' allows TF32 on NVIDIA GPUs
run_dir: runs/ppo_playground/${env.name}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}  # this run's directory

ppo:                        # null: Playground's tuned value for the task, else Brax's default
  num_timesteps: null       # Brax rounds this up to whole training steps per evaluation (see README)
  num_evals: null           # evaluations including the one before training
  num_envs: null
  num_eval_envs: null
  episode_length: null
  action_repeat: null
  unroll_length: null
  batch_size: null
  num_minibatches: null
  num_updates_per_batch: null
  num_resets_per_eval: null
  learning_rate: null
  entropy_cost: null
  discounting: null
  gae_lambda: null
  clipping_epsilon: null
  reward_scaling: null
  normalize_observations: null
  max_grad_norm: null
  vf_loss_coefficient: null
  normalize_advantage: null
  bootstrap_on_timeout: null
  deterministic_eval: null  # Brax's default false: the evaluation samples from the stochastic policy
  max_devices_per_host: null  # null: every local device (Brax's default)
  network_factory:          # arguments of brax.training.agents.ppo.networks.make_ppo_networks
    policy_hidden_layer_sizes: null
    value_hidden_layer_sizes: null
    policy_obs_key: null
    value_obs_key: null

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

hydra:
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/ppo_playground/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env.name}_s${seed}_${hydra.job.num}
  job:
    chdir: false
