#!/usr/bin/env bash
# bash .dr/go8.sh RUNS: the short-budget plan: PQN HopperHop 5e7 (issue 2)
# beside a TD3 CheetahRun 1e7 speed probe (issue 5; TD3PROBE=1, since it ran on 2026-12-21).
set -u
R=$1; mkdir -p "$R/baselines/logs"
(date -u; nvidia-smi -L; nproc; python3 -c "
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','gymnax','flashbax','chex']}); import jax; print(jax.devices())") > "$R/card.txt" 2>&1
d=$R/baselines/pqn_playground/HopperHop/s0-1
setsid nohup python3 purejaxql/pqn_playground.py env=HopperHop env.impl=jax num_seeds=2 num_evals=20 alg.total_timesteps=50000000 hydra.run.dir=$d > $R/baselines/logs/pqn_playground_HopperHop_s0-1.log 2>&1 < /dev/null &
[ "${TD3PROBE:-0}" = 1 ] && setsid nohup python3 purejaxql/td3_playground.py env=CheetahRun env.impl=jax num_seeds=2 alg.total_timesteps=10000000 num_evals=10 hydra.run.dir=$R/td3probe > $R/td3probe.log 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
