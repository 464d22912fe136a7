#!/usr/bin/env bash
# bash .dr/go7.sh RUNS: three streams side by side on one GPU.
#  1. PQN's 5e7 run on PQNFIRST (HopperHop: issue 2 needs it first), the remaining MinAtar baselines
#     (finished runs from MBDONE skipped), then PQN's 5e7 runs on the rest of PQNTASKS (FingerSpin)
#     into the baselines layout
#  2. TD3 on TD3TASKS at the comparison's budget (TD3=0 skips), one run per seed
#     (TD3VMAP=td3_playground vmaps both seeds in one run: about 12 min alone on an H100; a run
#     cut by the session's end starts again in the next, so shorter runs lose less)
#  3. PPO on PPOTASKS (PPO=0 skips), then a rerun of PPO's CheetahRun seed 1, which collapsed on
#     2026-12-21, into RUNS/ppo_diag/ with metrics.csv's parameter diagnostics (PPO_DIAG=0 skips)
set -u
R=$1; mkdir -p "$R"
PPO=${PPO:-1}; TD3=${TD3:-1}; PPO_DIAG=${PPO_DIAG:-1}; TD3VMAP=${TD3VMAP-}; MB=${MB:-0}  # MB=1 reruns missing MinAtar baselines (all twelve done since 2026-12-21)
TD3TASKS=${TD3TASKS:-"CheetahRun WalkerRun CartpoleSwingup HopperHop FingerSpin"}
PPOTASKS=${PPOTASKS:-"CheetahRun WalkerRun CartpoleSwingup HopperHop FingerSpin"}
PQNFIRST=${PQNFIRST:-HopperHop}; PQNTASKS=${PQNTASKS:-"HopperHop FingerSpin"}
MBDONE=${MBDONE:-benchmarks/results/2026-12-20_h200/minatar_baselines}
[ -d "$MBDONE" ] && mkdir -p "$R/minatar_baselines" && cp -r "$MBDONE"/. "$R/minatar_baselines/"
# finished comparison runs of earlier sessions (PQN HopperHop, PPO CheetahRun x2, WalkerRun s0 and CartpoleSwingup x2 on
# 2026-12-21, PPO HopperHop s0 on 2026-12-22; PQN FingerSpin, PPO FingerSpin s0 and TD3 CheetahRun s0 on 2026-12-22b;
# TD3 CheetahRun s1 and PPO FingerSpin s1 on 2026-12-22c; PPO WalkerRun s1 on 2026-12-22d; PPO HopperHop s1 on
# 2026-12-22e; PPO CheetahRun s2 on 2026-12-24): skipped. TD3 CartpoleSwingup (2026-12-22c), WalkerRun (2026-12-22d), HopperHop (2026-12-22e) and FingerSpin (2026-12-24) ran as vmapped pairs, in s0-1/, which this script's one-run-per-seed TD3 stream does not see, so it would train those seeds again
# (and with TD3VMAP=td3_playground, CheetahRun's as a pair). go13.sh, which knows both layouts, drives the runs left
BDONE=${BDONE:-"benchmarks/results/2026-12-21b_h100/baselines benchmarks/results/2026-12-21c_h100/baselines benchmarks/results/2026-12-22_h100/baselines benchmarks/results/2026-12-22b_h100/baselines benchmarks/results/2026-12-22c_h100/baselines benchmarks/results/2026-12-22d_h100/baselines benchmarks/results/2026-12-22e_h100/baselines benchmarks/results/2026-12-24_h100/baselines"}
for b in $BDONE; do [ -d "$b" ] && mkdir -p "$R/baselines" && cp -r "$b"/. "$R/baselines/"; done
for t in 2026-12-19_h200/CheetahRun 2026-12-19_h200/CartpoleSwingup 2026-12-20_h200/WalkerRun; do
  d="$R/baselines/pqn_playground/${t#*/}/s0-1"; mkdir -p "$d"; cp benchmarks/results/$t/{config.yaml,metrics.csv,summary.json} "$d/"
done
mkdir -p "$R/baselines/logs"
(date -u; nvidia-smi -L; nproc; python3 -c "
import jax, jaxlib, mujoco, mujoco_playground, brax, flax, optax, gymnax, flashbax
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','gymnax','flashbax','chex']}); print(jax.devices())") > "$R/card.txt" 2>&1
# PQN's 5e7 runs on the given tasks (the command of the earlier 5e7 runs), skipping finished ones
pqn_runs() {
  for t in "$@"; do
    d=$R/baselines/pqn_playground/$t/s0-1
    [ -f $d/summary.json ] && continue
    echo "== pqn $t $(date -u +%H:%M:%S)"
    python3 purejaxql/pqn_playground.py env=$t env.impl=jax num_seeds=2 num_evals=20 alg.total_timesteps=50000000 hydra.run.dir=$d > $R/baselines/logs/pqn_playground_${t}_s0-1.log 2>&1
  done
}
export -f pqn_runs; export R
setsid nohup bash -c "
date -u
pqn_runs $PQNFIRST
[ $MB = 1 ] && bash benchmarks/minatar_baselines.sh '$R/minatar_baselines' > '$R/minatar_baselines.log' 2>&1
date -u
pqn_runs $PQNTASKS
date -u
" > "$R/s1.txt" 2>&1 < /dev/null &
if [ "$TD3" = 1 ]; then
setsid nohup bash -c "
date -u
VMAP='$TD3VMAP' TASKS='$TD3TASKS' ALGS=td3_playground bash benchmarks/playground_baselines.sh '$R/baselines' env.impl=jax > '$R/td3.log' 2>&1
date -u
" > "$R/s2.txt" 2>&1 < /dev/null &
fi
if [ "$PPO" = 1 ]; then
setsid nohup bash -c "
date -u
TASKS='$PPOTASKS' ALGS=ppo_playground bash benchmarks/playground_baselines.sh '$R/baselines' env.impl=jax > '$R/ppo.log' 2>&1
date -u
d='$R/ppo_diag/CheetahRun/s1'
[ '$PPO_DIAG' = 1 ] && [ ! -f \$d/summary.json ] && python3 purejaxql/ppo_playground.py env=CheetahRun seed=1 ppo.num_timesteps=49152000 ppo.num_evals=11 ppo.num_resets_per_eval=5 env.impl=jax hydra.run.dir=\$d > '$R/ppo_diag.log' 2>&1
date -u
" > "$R/s3.txt" 2>&1 < /dev/null &
fi
sleep 1; echo "launched in $R"
