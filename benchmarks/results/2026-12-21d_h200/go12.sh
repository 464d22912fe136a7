#!/usr/bin/env bash
# bash .dr/go12.sh RUNS (warp installed, e.g. run by warp.sh): issue 2's last runs, PQN with impl warp
# to 5e7 steps, 2 seeds vmapped, the command of the earlier 5e7 runs. Two background streams:
#  1. CheetahRun with its default impl warp (the README's headline command, so far trained to 5e7
#     only with impl jax), then PQN's FingerSpin 5e7 run (impl jax) for the comparison (FS=0 skips)
#  2. WalkerRun with impl warp (faster end to end, slower raw: does it train as well and as fast?)
# Warp's solver messages are filtered out of the logs, which must stay under 4 MB to come back.
set -u
R=$1; mkdir -p "$R/warp5e7" "$R/baselines/logs"
FS=${FS:-1}
F="solver iterations\|To disable the print\|linesearch iter\|iterations limit\|^Module"
(date -u; nvidia-smi -L; nproc; python3 -c "
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','warp-lang']}); import jax; print(jax.devices())") > "$R/card.txt" 2>&1
P="purejaxql/pqn_playground.py num_seeds=2 num_evals=20 alg.total_timesteps=50000000"
setsid nohup bash -c "
date -u
python3 $P env=CheetahRun env.impl=warp hydra.run.dir='$R/warp5e7/CheetahRun' 2>&1 | grep -av '$F' > '$R/warp5e7/CheetahRun.log'
date -u
d='$R/baselines/pqn_playground/FingerSpin/s0-1'
[ '$FS' = 1 ] && python3 $P env=FingerSpin env.impl=jax hydra.run.dir=\$d > '$R/baselines/logs/pqn_playground_FingerSpin_s0-1.log' 2>&1
date -u
" > "$R/s1.txt" 2>&1 < /dev/null &
setsid nohup bash -c "
date -u
python3 $P env=WalkerRun env.impl=warp hydra.run.dir='$R/warp5e7/WalkerRun' 2>&1 | grep -av '$F' > '$R/warp5e7/WalkerRun.log'
date -u
" > "$R/s2.txt" 2>&1 < /dev/null &
setsid nohup bash -c 'while sleep 60; do date -u +%T; nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader; done' > "$R/gpu.txt" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
