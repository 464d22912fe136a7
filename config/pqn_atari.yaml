# Discrete PQN on Atari through envpool (the authors' preset).
#   python purejaxql/pqn_atari.py env=Pong-v5 [alg.lr=1e-4] [num_seeds=3] [wandb.mode=online]
# `env` is any envpool name with discrete actions: Atari games (<Game>-v5) use the Nature CNN,
# vector tasks (e.g. LunarLander-v3) an MLP; env_kwargs an env does not take are dropped.
# The resolved config is saved in the run directory.
env: Pong-v5

env_kwargs:                 # passed to envpool.make (null: envpool's default); ale maps them
  episodic_life: true       # a life loss is a terminal for learning (scores are whole games)
  reward_clip: true         # learn from sign(reward); scores stay raw
  repeat_action_probability: 0.0  # sticky actions; 0.25 = Machado et al. (2018)
  frame_skip: 4
  noop_max: 30
  stack_num: 4
  img_height: 84
  img_width: 84
  gray_scale: true
  max_episode_steps: null   # envpool's default: 27000 agent steps (108k frames) for Atari

alg:
  total_timesteps: 50000000 # env steps per seed
  num_envs: 128
  num_steps: 32
  num_epochs: 2
  num_minibatches: 32
  lr: 0.00025               # RAdam
  lr_linear_decay: true     # linearly to 0 over training
  max_grad_norm: 10.0
  gamma: 0.99
  lam: 0.65
  eps_start: 1.0
  eps_finish: 0.001
  eps_decay: 0.1            # fraction of training over which epsilon decays
  mlp_hidden: [256, 256]    # torso for vector observations (images use the Nature CNN)

seed: 0
num_seeds: 1                # seeds vmapped in one jit over one envpool of num_seeds * num_envs envs
num_logs: 100               # logging points (metrics.csv rows per seed)
env_threads: 0              # envpool worker threads (0: one per core)
env_backend: auto           # envpool | ale (ale-py's vector env, for Atari games where envpool
                            # cannot be installed: pip install -e '.[ale]'); auto: envpool if it
                            # imports, else ale-py. ale has no XLA step (callback or host)
env_interface: auto         # xla: envpool's XLA step inside the jit; callback: its Python step
                            # through an io_callback inside the jit; host: its Python step from a
                            # Python loop between jitted policy and update steps; auto: xla on CPU,
                            # host on GPUs (where both in-jit interfaces returned wrong env data)
matmul_precision: default   # 'highest' forces float32 matmuls on GPUs (slower)

mode: train                 # train | eval | plot (the last two use an existing run_dir)
run_dir: runs/pqn_atari/${env}/${now:%Y-%m-%d_%H-%M-%S}_s${seed}  # this run's directory
resume: false               # true: continue the interrupted run in run_dir from its last checkpoint;
                            # resume=<run dir> is short for run_dir=<run dir> resume=true
                            # (the envs restart with fresh games: envpool's state cannot be saved)
checkpoint_every: 1         # logging chunks between checkpoints (the last chunk always writes one)
eval:
  episodes: 30              # mode=eval: whole games (every life, raw rewards) per seed
  epsilon: 0.0              # mode=eval: 0 is the greedy policy (0.001: epsilon-greedy at that rate)

wandb:
  mode: disabled            # disabled | offline | online
  project: purejaxql
  entity: null

hydra:
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/pqn_atari/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env}_s${seed}_${hydra.job.num}
  output_subdir: .hydra/${mode}  # eval/plot in a run directory keep the training's record
  job:
    chdir: false
