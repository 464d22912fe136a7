# PQN on the MinAtar games of gymnax.
#   python purejaxql/pqn_minatar.py env=Breakout-MinAtar [num_seeds=10] [alg.lr=1e-3]
# `env`: Breakout-MinAtar, Asterix-MinAtar, Freeway-MinAtar or SpaceInvaders-MinAtar.
# The resolved config is saved in the run directory (run_dir); resume, eval and plot use it:
#   python purejaxql/pqn_minatar.py resume=runs/x
#   python purejaxql/pqn_minatar.py mode=eval|plot run_dir=runs/x
env: Breakout-MinAtar

seed: 0
num_seeds: 1                # seeds vmapped in one jit (seed, seed+1, ...)
matmul_precision: default   # 'highest' forces float32 matmuls on GPUs (slower; JAX's default allows TF32)
num_evals: 20               # greedy evaluations during training (the last is the final one)

mode: train                 # train | eval | plot (the last two use an existing run_dir)
run_dir: runs/pqn_minatar/${env}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}  # this run's directory
resume: false               # true: continue the interrupted run in run_dir from its last checkpoint;
                            # resume=<run dir> is short for run_dir=<run dir> resume=true
checkpoint_every: 1         # evaluation chunks between checkpoints (the last chunk always writes one)
eval:
  episodes: 100             # mode=eval: episodes of the greedy policy per seed

parallel:                   # several GPUs (one device: the same code on a one-device mesh)
  mode: data                # data: split each seed's envs over the devices, average gradients;
                            # seeds: put the vmapped seeds on different devices
  num_devices: null         # null: all devices (jax.devices()); an int: the first that many
  distributed: false        # multi-host: call jax.distributed.initialize() first (see README) with
  coordinator_address: null # ... these three, e.g. host0:1234, 2, 0..1; null: JAX detects them
  num_processes: null       #     (SLURM, Open MPI, Kubernetes) or, for the address, reads
  process_id: null          #     JAX_COORDINATOR_ADDRESS

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

# The authors' MinAtar preset.
alg:
  total_timesteps: 10000000
  num_envs: 128
  num_steps: 32             # rollout length per update
  num_epochs: 2
  num_minibatches: 32       # per epoch
  conv_filters: 16          # one 3x3 'VALID' conv ...
  conv_kernel: 3
  hidden: 128               # ... and one dense layer, LayerNorm + ReLU after each
  lr: 5.0e-4                # RAdam, linearly annealed to lr_end over training
  lr_end: 0.0
  max_grad_norm: 10.0
  gamma: 0.99
  lam: 0.65
  eps_start: 1.0            # epsilon-greedy exploration, linear from eps_start to eps_end ...
  eps_end: 0.05
  eps_decay_fraction: 0.1   # ... over this fraction of training
  truncation: bootstrap     # bootstrap | terminal: how a time-limit end is treated
  num_eval_envs: 128

hydra:
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/pqn_minatar/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env}_s${seed}_${hydra.job.num}
  output_subdir: .hydra/${mode}  # eval/plot in a run directory keep the training's record
  job:
    chdir: false
