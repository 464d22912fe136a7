#!/usr/bin/env bash
# bash .dr/go3.sh RUNS: a Playground task (PT, 2 seeds, PS steps) and Breakout (BRK steps) side by side;
# after the Playground run, benchmarks/minatar_baselines.sh (MB=0 skips it)
set -u
R=$1; mkdir -p "$R"
PT=${PT:-WalkerRun}; PS=${PS:-50000000}; BRK=${BRK:-10000000}; THR=${THR:-14}; MB=${MB:-1}
(date -u; nvidia-smi -L; nproc; python3 -c "
import jax, jaxlib, mujoco, mujoco_playground, brax, envpool, flax, optax, gymnax, flashbax
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','envpool','flax','optax','gymnax','flashbax','chex']}); print(jax.devices())") > "$R/card.txt" 2>&1
setsid nohup bash -c "
date -u
[ $PT = none ] || python3 purejaxql/pqn_playground.py env=$PT env.impl=jax num_seeds=2 num_evals=20 alg.total_timesteps=$PS hydra.run.dir='$R/$PT' > '$R/$PT.log' 2>&1
date -u
[ $MB = 1 ] && bash benchmarks/minatar_baselines.sh '$R/minatar_baselines' > '$R/minatar_baselines.log' 2>&1
date -u
" > "$R/pg.txt" 2>&1 < /dev/null &
if [ "$BRK" != 0 ]; then
setsid nohup bash -c "date -u; python3 purejaxql/pqn_atari.py env=Breakout-v5 alg.total_timesteps=$BRK num_logs=40 env_threads=$THR hydra.run.dir='$R/Breakout' > '$R/Breakout.log' 2>&1; date -u" > "$R/brk.txt" 2>&1 < /dev/null &
fi
sleep 1; echo "launched in $R"
