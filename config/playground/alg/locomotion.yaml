# Locomotion preset (authors' published hyperparameters).
total_timesteps: 100000000
num_envs: 4096
num_steps: 32
num_epochs: 4
num_minibatches: 32
actor_hidden: [256, 128]
critic_hidden: [1024, 1024]
num_critics: 1
normalize_obs: true
normalize_reward: true
lr_start: 5.0e-4            # RAdam, linearly annealed to lr_end over training
lr_end: 5.0e-6
max_grad_norm: 1.0
gamma: 0.95
lam: 0.99
sigma_start: 1.0            # exploration noise std (in units of the half action range)
sigma_end: 0.2
sigma_decay_fraction: 0.9   # fraction of training over which sigma decays
penalty_tau: 0.15           # actor penalty threshold ...
penalty_beta: 50.0          # ... and coefficient (0 disables it)
bootstrap: greedy           # V(s') = Q(s', pi(s')) [greedy] or Q(s', a'_executed) [executed]
truncation: bootstrap       # bootstrap | terminal: how a time-limit end is treated
action_low: -1.0
action_high: 1.0
num_eval_envs: 128
