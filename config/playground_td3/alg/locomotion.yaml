# Locomotion preset: FastTD3's MuJoCo Playground defaults (fast_td3/hyperparams.py,
# MuJoCoPlaygroundArgs on top of BaseArgs). Per-task FastTD3 settings are not applied here, e.g.
# Go1 tasks: alg.std_min=0.2 alg.std_max=0.8 alg.policy_noise=0.2 alg.num_updates=8.
total_timesteps: 100000000  # env steps: pqn_playground's locomotion budget (FastTD3: 5.1e7 for Go1,
                            # 1.0e8 for G1/T1, 1.5e8 by default, at 1024 envs)
num_envs: 1024
num_eval_envs: 128          # as pqn_playground (FastTD3 evaluates on 1024 envs)
buffer_size: 10240          # steps per env (FastTD3: 1024 * 10), 1.05e7 transitions in all
batch_size: 32768           # transitions per gradient step
num_updates: 2              # gradient steps per vector env step
policy_frequency: 2         # actor update every 2nd gradient step (TD3's delayed policy update)
learning_starts: 10         # vector env steps before the first gradient step (at least n_steps)
n_steps: 1                  # n-step return (FastTD3: 1 for Playground by default)
gamma: 0.97
tau: 0.1                    # Polyak rate of the target critics, applied after every gradient step
policy_noise: 0.001         # target policy smoothing std ...
noise_clip: 0.5             # ... clipped to +-noise_clip (both in units of the half action range)
std_min: 0.001             # exploration std drawn per env from U(std_min, std_max),
std_max: 0.4                # redrawn when that env's episode ends
actor_hidden: [512, 256, 128]
critic_hidden: [1024, 512, 256]
num_critics: 2
clipped_double_q: true      # min over critics in target and actor loss (false: mean)
layer_norm: true            # LayerNorm after each hidden Dense (FastTD3's MLPs have none)
compute_dtype: bfloat16     # hidden-layer matmuls in bfloat16 (FastTD3's amp=True, amp_dtype=bf16); parameters,
                            # LayerNorm, output layers, losses and optimiser stay float32; float32: all float32
                            # at matmul_precision (the physics always uses matmul_precision)
init_scale: 0.01            # std of the actor's output-layer weights at init
target_actor: false         # FastTD3 smooths pi(s') of the online actor; true: a Polyak target actor (TD3)
normalize_obs: true
actor_lr: 3.0e-4            # AdamW, cosine from *_lr to *_lr_end (equal: constant, FastTD3's default)
critic_lr: 3.0e-4
actor_lr_end: 3.0e-4
critic_lr_end: 3.0e-4
weight_decay: 0.1
max_grad_norm: 0.0          # 0: no gradient clipping (FastTD3's default)
truncation: bootstrap       # bootstrap | terminal: how a time-limit end is treated
action_low: -1.0
action_high: 1.0
