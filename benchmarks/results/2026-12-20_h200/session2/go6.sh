#!/usr/bin/env bash
# bash .dr/go6.sh RUNS: the DMC target ablation (ABL=1: four variants side by side, CartpoleSwingup)
# beside the remaining MinAtar baselines (MB=1; finished runs from MBDONE skipped); after both, the
# Playground baselines (PB=1; PQN's earlier 5e7 runs are copied in as finished runs; PBDONE too)
set -u
R=$1; mkdir -p "$R"
MB=${MB:-1}; PB=${PB:-1}; ABL=${ABL:-1}; ABL_SEEDS=${ABL_SEEDS:-4}; ABL_STEPS=${ABL_STEPS:-10000000}
MBDONE=${MBDONE:-benchmarks/results/2026-12-20_h200/minatar_baselines}; PBDONE=${PBDONE:-none}
[ -d "$MBDONE" ] && mkdir -p "$R/minatar_baselines" && cp -r "$MBDONE"/. "$R/minatar_baselines/"
for t in 2026-12-19_h200/CheetahRun 2026-12-19_h200/CartpoleSwingup 2026-12-20_h200/WalkerRun; do
  d="$R/baselines/pqn_playground/${t#*/}/s0-1"; mkdir -p "$d"; cp benchmarks/results/$t/{config.yaml,metrics.csv,summary.json} "$d/"
done
[ -d "$PBDONE" ] && cp -r "$PBDONE"/. "$R/baselines/"
(date -u; nvidia-smi -L; nproc; python3 -c "
import jax, jaxlib, mujoco, mujoco_playground, brax, envpool, flax, optax, gymnax, flashbax
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','envpool','flax','optax','gymnax','flashbax','chex']}); print(jax.devices())") > "$R/card.txt" 2>&1
setsid nohup bash -c "
date -u
if [ $ABL = 1 ]; then
  mkdir -p '$R/abl'
  for v in greedy:bootstrap executed:bootstrap greedy:terminal executed:terminal; do
    python3 benchmarks/ablate_targets.py --env CartpoleSwingup --seeds $ABL_SEEDS --variants \$v --out '$R/abl/abl_'\${v/:/_}.json \
      alg.total_timesteps=$ABL_STEPS num_evals=10 > '$R/abl/abl_'\${v/:/_}.log 2>&1 &
  done
  wait
  python3 benchmarks/ablate_targets.py --combine '$R'/abl/abl_greedy_bootstrap.json '$R'/abl/abl_executed_bootstrap.json '$R'/abl/abl_greedy_terminal.json '$R'/abl/abl_executed_terminal.json > '$R/abl/combined.md' 2>&1
fi
date -u
" > "$R/abl.txt" 2>&1 < /dev/null &
setsid nohup bash -c "
date -u
[ $MB = 1 ] && bash benchmarks/minatar_baselines.sh '$R/minatar_baselines' > '$R/minatar_baselines.log' 2>&1
date -u
while pgrep -f '^python3 benchmarks/ablate_targets.py' > /dev/null; do sleep 10; done
date -u
[ $PB = 1 ] && bash benchmarks/playground_baselines.sh '$R/baselines' env.impl=jax > '$R/baselines.log' 2>&1
date -u
" > "$R/bl.txt" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
