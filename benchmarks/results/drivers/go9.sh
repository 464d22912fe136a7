#!/usr/bin/env bash
# bash .dr/go9.sh RUNS: the under-1,000-s plan, one job after another so each has the GPU alone:
#  1. the clean speed table (issue 2): raw stepping and end-to-end PQN training, impl jax, 3 tasks
#  2. the TD3 CheetahRun 1e7 speed probe (issue 5), 2 seeds vmapped, cut at 420 s
set -u
R=$1; mkdir -p "$R"
(date -u; nvidia-smi -L; nproc; python3 -c "
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','gymnax','flashbax','chex']}); import jax; print(jax.devices())") > "$R/card.txt" 2>&1
setsid nohup bash -c "
date -u
python3 benchmarks/playground_speed.py --tasks CheetahRun CartpoleSwingup WalkerRun --impls jax --num-envs 1024 --steps 100 --e2e-impl jax --e2e-updates 40 --e2e-seeds 2 --out '$R/bench.json' 2>&1 | grep -v 'solver iterations\|To disable the print\|linesearch iter\|^Module' > '$R/bench.log'
date -u
timeout 420 python3 purejaxql/td3_playground.py env=CheetahRun env.impl=jax num_seeds=2 alg.total_timesteps=10000000 num_evals=10 hydra.run.dir='$R/td3probe' > '$R/td3probe.log' 2>&1
date -u
" > "$R/s1.txt" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
