# PPO on the MinAtar games of gymnax (the on-policy actor-critic baseline for pqn_minatar.py).
#   python purejaxql/ppo_minatar.py env=Breakout-MinAtar [num_seeds=4] [alg.lr=1e-3]
# `env`: Breakout-MinAtar, Asterix-MinAtar, Freeway-MinAtar or SpaceInvaders-MinAtar.
# The resolved config is saved in the run directory.
env: Breakout-MinAtar

seed: 0
num_seeds: 1                # seeds vmapped in one jit (seed, seed+1, ...)
matmul_precision: default   # 'highest' forces float32 matmuls on GPUs (slower; JAX's default allows TF32)
num_evals: 20               # evaluations during training (the last is the final one)

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

# Source: purejaxrl's MinAtar PPO settings ("briefly tuned to do well on Gymnax's MinAtar
# environments", examples/brax_minatar.ipynb of github.com/luchris429/purejaxrl): separate actor
# and critic MLPs of 2 x 64 ReLU on the flattened image, Adam (eps 1e-5) at 5e-3 annealed
# linearly to 0, 64 envs x 128 steps, 4 epochs x 8 minibatches, gamma 0.99, GAE lambda 0.95,
# clip 0.2 (ratio and value), entropy 0.01, value 0.5, grad norm 0.5, 1e7 steps.
# The PQN authors' own PPO baseline (mttga/purejaxql, ppo_minatar.py) differs only in its network
# and entropy bonus: alg.torso=conv alg.hidden=[128] alg.ent_coef=1e-4.
alg:
  total_timesteps: 10000000
  num_envs: 64
  num_steps: 128            # rollout length per update
  num_epochs: 4
  num_minibatches: 8        # per epoch
  torso: mlp                # mlp (purejaxrl) | conv (one 3x3 'VALID' conv with ReLU first)
  hidden: [64, 64]          # dense layers of actor and critic (each has its own)
  conv_filters: 16          # used with torso=conv
  conv_kernel: 3
  lr: 5.0e-3                # Adam (eps 1e-5) ...
  anneal_lr: true           # ... lr * (1 - update / num_updates)
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2             # probability-ratio clip, also the value clip
  ent_coef: 0.01
  vf_coef: 0.5
  truncation: bootstrap     # bootstrap | terminal: how a time-limit end is treated
  eval_policy: sample       # sample (the stochastic policy PPO trains) | greedy (argmax)
  num_eval_envs: 128

hydra:
  run:
    dir: runs/ppo_minatar/${env}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}
  sweep:
    dir: runs/ppo_minatar/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env}_s${seed}_${hydra.job.num}
  job:
    chdir: false
