#!/usr/bin/env bash
# bash .dr/go10.sh RUNS: PQN HopperHop 5e7 (issue 2; go8's command) beside Playground's Brax PPO
# on PPOTASKS at the comparison's budget, 2 seeds one after another (issue 5; also PPO's GPU speed).
set -u
R=$1; mkdir -p "$R/baselines/logs"
PPOTASKS=${PPOTASKS:-"CheetahRun WalkerRun CartpoleSwingup HopperHop FingerSpin"}
bash .dr/go8.sh "$R"
setsid nohup bash -c "
date -u
TASKS='$PPOTASKS' ALGS=ppo_playground bash benchmarks/playground_baselines.sh '$R/baselines' env.impl=jax > '$R/ppo.log' 2>&1
date -u
" > "$R/s3.txt" 2>&1 < /dev/null &
setsid nohup bash -c 'while sleep 60; do date -u +%T; nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader; done' > "$R/gpu.txt" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
