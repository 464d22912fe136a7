# Actor-critic PQN on MuJoCo Playground.
#   python purejaxql/pqn_playground.py env=CheetahRun [alg.lr_start=3e-4] [num_seeds=5]
# `env=<Task>` picks config/playground/env/<Task>.yaml, which selects the preset of the task's
# domain (config/playground/alg/{dm_control,locomotion,manipulation}.yaml) and any per-task overrides.
# Force another preset with alg=<preset>. The resolved config is saved in the run directory.
defaults:
  - _self_
  - env: CheetahRun

env:
  name: ???                 # set by config/env/<Task>.yaml
  impl: jax                 # physics backend: jax (pure MJX) or warp (MuJoCo Warp; falls back to jax if unavailable)
  full_reset: false         # false: a finished episode restarts from its env's cached start state (Playground's default)
  randomize: true           # use Playground's domain randomiser where the task has one
  menagerie_path: null      # local mujoco_menagerie checkout (locomotion and manipulation tasks)
  actor_obs_key: state      # for dict observations: what the actor sees ...
  critic_obs_key: privileged_state  # ... and what the critic sees
  overrides: {}             # extra Playground env config entries, e.g. {naconmax: 200000}

seed: 0
num_seeds: 1                # seeds vmapped in one jit (seed, seed+1, ...)
matmul_precision: highest   # float32 matmuls; 'default' allows TF32 on NVIDIA GPUs (faster, but
                            # Playground's maintainers report TF32 can hurt training)
num_evals: 20               # evaluations of the deterministic policy during training (the last is the final one)

mode: train                 # train | eval | video | export | plot (the last four use an existing run_dir)
run_dir: runs/pqn_playground/${env.name}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}  # this run's directory
resume: false               # true: continue the interrupted run in run_dir from its last checkpoint;
                            # resume=<run dir> is short for run_dir=<run dir> resume=true
checkpoint_every: 1         # evaluation chunks between checkpoints (the last chunk always writes one)
checkpoint_envs: true       # false: leave the env states out (WalkerRun, 2 seeds: 37 MB instead of 68 MB);
                            # a run resumed from such a checkpoint starts new episodes in every env
eval:
  episodes: 100             # mode=eval: episodes of the deterministic policy per seed
video:
  seed: null                # mode=video: which seed of the run (null: its first)
  frames: null              # frames to render (null: one whole episode)
  width: 640
  height: 480
  camera: null              # a camera of the task's model (null: Playground's default view)

parallel:                   # several GPUs (one device: the same code on a one-device mesh)
  mode: data                # data: split each seed's envs over the devices, average gradients
                            # and normaliser statistics; seeds: the vmapped seeds on different devices
  num_devices: null         # null: all devices (jax.devices()); an int: the first that many
  distributed: false        # multi-host: call jax.distributed.initialize() first (see README) with
  coordinator_address: null # ... these three, e.g. host0:1234, 2, 0..1; null: JAX detects them
  num_processes: null       #     (SLURM, Open MPI, Kubernetes) or, for the address, reads
  process_id: null          #     JAX_COORDINATOR_ADDRESS

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

hydra:
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/pqn_playground/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env.name}_s${seed}_${hydra.job.num}
  output_subdir: .hydra/${mode}  # eval/video/... in a run directory keep the training's record
  job:
    chdir: false
