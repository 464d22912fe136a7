# Double DQN on the MinAtar games of gymnax (the replay-buffer baseline for pqn_minatar.py).
#   python purejaxql/dqn_minatar.py env=Breakout-MinAtar [num_seeds=4] [alg.lr=1e-4]
# `env`: Breakout-MinAtar, Asterix-MinAtar, Freeway-MinAtar or SpaceInvaders-MinAtar.
# The resolved config is saved in the run directory.
env: Breakout-MinAtar

seed: 0
num_seeds: 1                # seeds vmapped in one jit (seed, seed+1, ...)
matmul_precision: default   # 'highest' forces float32 matmuls on GPUs (slower; JAX's default allows TF32)
num_evals: 20               # greedy evaluations during training (the last is the final one)

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

# Sources. The MinAtar paper's DQN (Young & Tian 2019, arXiv:1903.03176, and its examples/dqn.py):
# network, replay buffer of 1e5, target network copied every 1000 updates, Huber loss, gamma 0.99,
# learning starts after 5000 transitions. Double-DQN target (van Hasselt et al. 2016). Adam at
# 2.5e-4 (purejaxrl's dqn.py, a port of CleanRL's dqn_jax.py; MinAtar used RMSProp at 2.5e-4).
# Adapted to vectorised envs: every env takes 4 steps per iteration (DQN's update period of 4,
# Mnih et al. 2015 / Dopamine), followed by 8 gradient steps on minibatches of 128, so each
# transition is sampled twice on average and the run does 156k gradient steps of 128 -- the same
# as the PQN MinAtar preset (2 epochs x 32 minibatches of 128 per 4096 transitions): the two are
# compared at equal compute. Exploration as in the PQN preset (1.0 -> 0.05 over 10%).
alg:
  total_timesteps: 10000000
  num_envs: 128
  num_steps: 4              # env steps of every env per iteration (512 transitions)
  num_grad_steps: 8         # gradient steps per iteration, each on a fresh minibatch
  batch_size: 128           # transitions per minibatch, sampled uniformly from the buffer
  buffer_size: 100000       # transitions kept (the last ones)
  learning_starts: 5000     # transitions collected before the first gradient step
  double: true              # Double-DQN target; false for the DQN target max_a Q_target(s', a)
  target_update_interval: 1000  # gradient steps between target-network updates ...
  tau: 1.0                  # ... target <- tau * online + (1 - tau) * target (1.0: hard copy)
  loss: huber               # huber | mse
  conv_filters: 16          # one 3x3 'VALID' conv ...
  conv_kernel: 3
  hidden: 128               # ... and one dense layer, ReLU after each
  layer_norm: false         # true: PQN's LayerNorm after both layers
  lr: 2.5e-4                # Adam, linear from lr to lr_end over training (equal: constant)
  lr_end: 2.5e-4
  max_grad_norm: 10.0
  gamma: 0.99
  eps_start: 1.0            # epsilon-greedy exploration, linear from eps_start to eps_end ...
  eps_end: 0.05
  eps_decay_fraction: 0.1   # ... over this fraction of training
  truncation: bootstrap     # bootstrap | terminal: how a time-limit end is treated
  num_eval_envs: 128

hydra:
  run:
    dir: runs/dqn_minatar/${env}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}
  sweep:
    dir: runs/dqn_minatar/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env}_s${seed}_${hydra.job.num}
  job:
    chdir: false
