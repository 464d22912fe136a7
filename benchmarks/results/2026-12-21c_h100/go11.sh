#!/usr/bin/env bash
# bash .dr/go11.sh RUNS: issue 2 first. Two background streams on one GPU:
#  1. the DM Control target ablation (ablate_targets.py, CartpoleSwingup, 4 vmapped seeds, 1e7 env
#     steps, the four variants one after another in one process: ABL=0 skips)
#  2. PQN's 5e7 FingerSpin run (the comparison's last PQN run), then Playground's PPO on PPOTASKS;
#     the finished runs of BDONE are copied in first and skipped (S2=0 skips this stream, so the
#     ablation has the GPU to itself)
set -u
R=$1; mkdir -p "$R/baselines/logs" "$R/abl"
ABL=${ABL:-1}; S2=${S2:-1}; ABL_SEEDS=${ABL_SEEDS:-4}; ABL_STEPS=${ABL_STEPS:-10000000}
PPOTASKS=${PPOTASKS:-"WalkerRun CheetahRun CartpoleSwingup HopperHop FingerSpin"}
BDONE=${BDONE:-benchmarks/results/2026-12-21b_h100/baselines}
[ -d "$BDONE" ] && cp -r "$BDONE"/. "$R/baselines/"
for t in 2026-12-19_h200/CheetahRun 2026-12-19_h200/CartpoleSwingup 2026-12-20_h200/WalkerRun; do
  d="$R/baselines/pqn_playground/${t#*/}/s0-1"; mkdir -p "$d"; cp benchmarks/results/$t/{config.yaml,metrics.csv,summary.json} "$d/"
done
(date -u; nvidia-smi -L; nproc; python3 -c "
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','gymnax','flashbax','chex']}); import jax; print(jax.devices())") > "$R/card.txt" 2>&1
if [ "$ABL" = 1 ]; then
setsid nohup bash -c "
date -u
python3 benchmarks/ablate_targets.py --env CartpoleSwingup --seeds $ABL_SEEDS --out '$R/abl/abl.json' alg.total_timesteps=$ABL_STEPS num_evals=10 > '$R/abl/abl.log' 2>&1
date -u
" > "$R/abl.txt" 2>&1 < /dev/null &
fi
[ "$S2" = 1 ] && setsid nohup bash -c "
date -u
d='$R/baselines/pqn_playground/FingerSpin/s0-1'
[ -f \$d/summary.json ] || python3 purejaxql/pqn_playground.py env=FingerSpin env.impl=jax num_seeds=2 num_evals=20 alg.total_timesteps=50000000 hydra.run.dir=\$d > '$R/baselines/logs/pqn_playground_FingerSpin_s0-1.log' 2>&1
date -u
TASKS='$PPOTASKS' ALGS=ppo_playground bash benchmarks/playground_baselines.sh '$R/baselines' env.impl=jax > '$R/ppo.log' 2>&1
date -u
" > "$R/s2.txt" 2>&1 < /dev/null &
setsid nohup bash -c 'while sleep 60; do date -u +%T; nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader; done' > "$R/gpu.txt" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
