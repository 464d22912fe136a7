# TD3 on MuJoCo Playground, FastTD3's recipe without its distributional critic.
#   python purejaxql/td3_playground.py env=CheetahRun [num_seeds=2] [alg.total_timesteps=2e7]
# `env=<Task>` picks config/playground/env/<Task>.yaml, the task files shared with
# pqn_playground.py (config/playground is on the search path below). Each task file
# selects its domain's preset with `/alg: <domain>`, which resolves to this folder's
# alg/{dm_control,locomotion,manipulation}.yaml (the primary config folder is searched first),
# and sets the task's env.impl. The few per-task `alg` values in those files were published by
# the PQN authors and apply here too: gamma for four locomotion tasks (0.97, FastTD3's own
# Playground value anyway) and gamma 0.95 for PandaPickCube(Orientation), whose `alg.lam` TD3
# does not use. Any key can be overridden (alg.<key>=...); alg=<preset> forces another preset.
defaults:
  - _self_
  - env: CheetahRun

algorithm: td3_playground   # how purejaxql.compare labels these runs

env:
  name: ???                 # set by config/playground/env/<Task>.yaml
  impl: jax                 # physics backend: jax (pure MJX) or warp (MuJoCo Warp; falls back to jax if unavailable)
  full_reset: false         # false: a finished episode restarts from its env's cached start state (Playground's default)
  randomize: true           # use Playground's domain randomiser where the task has one (as pqn_playground; FastTD3 defaults to off)
  menagerie_path: null      # local mujoco_menagerie checkout (locomotion and manipulation tasks)
  actor_obs_key: state      # for dict observations: what the actor sees ...
  critic_obs_key: privileged_state  # ... and what the critic sees
  overrides: {}             # extra Playground env config entries, e.g. {naconmax: 200000}

seed: 0
num_seeds: 1                # seeds vmapped in one jit (seed, seed+1, ...)
matmul_precision: highest   # float32 matmuls in the physics (and the networks with alg.compute_dtype=float32); 'default' allows TF32 on NVIDIA GPUs
num_evals: 20               # evaluations of the deterministic policy during training (the last is the final one)

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

hydra:
  searchpath:               # ${purejaxql_root:} is the repository root (registered by the script)
    - file://${purejaxql_root:}/config/playground
  run:
    dir: runs/td3_playground/${env.name}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}
  sweep:
    dir: runs/td3_playground/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env.name}_s${seed}_${hydra.job.num}
  job:
    chdir: false
