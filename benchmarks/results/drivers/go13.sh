#!/usr/bin/env bash
# bash .dr/go13.sh RUNS: QUEUE's runs (it ran the comparison's last ones) one after another in the background, in
# QUEUE's order, so the GPU runs one job at a time and the session's end cuts at most one run (in
# the 42nd session three streams side by side left two runs cut at 50%; with the other two killed,
# PQN's FingerSpin run finished its last half in under four minutes). Finished runs (copied in from
# BDONE, as go7.sh does) are skipped, and so is a run whose estimated time no longer fits before
# the deadline, BUDGET_S seconds from launch (give the device time left minus about 90 s: the start
# of the machine, the calls' gaps and the last wait.sh's tar); a shorter one later in the queue may
# still fit. Estimates (EST, seconds alone on an H100, compile included) grow by the largest
# measured/estimated ratio of the algorithm's finished runs of as many seeds so far (plus 10%; it
# can shrink them too); every run's time goes to
# RUNS/times.txt. The command of each run is playground_baselines.sh's (a QUEUE seed A-B is one
# run of seeds A..B vmapped, as its VMAP runs).
# Follow it with `bash .dr/wait.sh RUNS S $OUT` (it waits for the queue's own process too).
set -u
R=$1; mkdir -p "$R/baselines/logs"
if [ "${2-}" != --queue ]; then
  BUDGET_S=${BUDGET_S:?"give BUDGET_S, the seconds from now that the queue may use, e.g. BUDGET_S=1600"}
  # every run of the comparison is done since the 47th session: say which runs to add
  [ -n "${QUEUE-}" ] || { echo "go13.sh: the comparison's runs are all done; give QUEUE, e.g. QUEUE=ppo_playground:CheetahRun:3 for another seed"; exit 2; }
  BDONE=${BDONE:-"benchmarks/results/2026-12-21b_h100/baselines benchmarks/results/2026-12-21c_h100/baselines benchmarks/results/2026-12-22_h100/baselines benchmarks/results/2026-12-22b_h100/baselines benchmarks/results/2026-12-22c_h100/baselines benchmarks/results/2026-12-22d_h100/baselines benchmarks/results/2026-12-22e_h100/baselines benchmarks/results/2026-12-24_h100/baselines"}
  for b in $BDONE; do [ -d "$b" ] && cp -r "$b"/. "$R/baselines/"; done
  (date -u; nvidia-smi -L; nproc; python3 -c "
import jax, mujoco, mujoco_playground, brax, flax, optax, flashbax
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','flashbax','chex']}); print(jax.devices())") > "$R/card.txt" 2>&1
  DEADLINE=$(($(date +%s) + BUDGET_S)) setsid nohup bash "$0" "$R" --queue > "$R/queue.txt" 2>&1 < /dev/null &
  sleep 1; echo "queue launched in $R (deadline in ${BUDGET_S}s)"; exit 0
fi
: "${DEADLINE:?}"
# TD3's seeds left as vmapped pairs (A-B: seed=A num_seeds=2, one compile and one run directory
# s0-1 for both, as PQN's runs: one compile instead of two, and both seeds' networks in each
# kernel; CartpoleSwingup's pair took 619 s and CheetahRun's seed 1 alone 490 s on an H100,
# 2026-12-22c). Longest first (WalkerRun's pair took 1,155 s, 2026-12-22d; HopperHop's 1,082 s,
# 2026-12-22e; FingerSpin's 880 s, 800 s of training, 66 s of compile, 2026-12-24). Every run of
# the comparison is done since the 47th session (TD3 FingerSpin 0-1 and a third PPO CheetahRun
# seed, 2026-12-24), so QUEUE has no default: give the runs to add, e.g. more seeds
QUEUE=${QUEUE:?"give QUEUE"}
# PPO FingerSpin: 250 s measured alone (2026-12-22b), 275 s (2026-12-22c); WalkerRun: 436 s alone
# (2026-12-22d, against 450); HopperHop: 441 s alone (2026-12-22e, against 600). TD3 one seed alone: CheetahRun
# seed 1 took 490 s (409 s of training, 69 s of compile; 2026-12-22c) against the 770 s upper
# bound below: 100 s of compile plus 607 s of networks (two vmapped CheetahRun seeds' probe,
# 2026-12-21, 148 s for 1e7 env steps alone on an H100 scaled to 5e7, less their physics) plus one
# seed's physics at the raw stepping speeds (WalkerRun 160,653 env steps/s on an H100: 306 s;
# CheetahRun 60 s; CartpoleSwingup 11 s; HopperHop taken as WalkerRun, FingerSpin as twice
# CheetahRun). A pair's (ALG:TASK:2), since 2026-12-22c from CartpoleSwingup's measured pair
# (619 s: 34 s of compile, 573 s of training, 12 s of start and evaluation writes; 573 s less two
# seeds' 11 s of physics leaves 551 s of networks, against the probe's 607 s), plus 10%: 105 s of
# compile (the CheetahRun pair probe's, an upper bound) + 551 + two seeds' physics + 12, so
# WalkerRun (105 + 551 + 612 + 12) x 1.1 = 1408 and FingerSpin (105 + 551 + 240 + 12) x 1.1 = 999.
# WalkerRun's pair then took 1,155 s (1,063 s of training, 77 s of compile; 2026-12-22d): its
# physics cost 490 s more than CartpoleSwingup's pair, not the 590 s of twice one seed's, so
# HopperHop's pair (physics taken as WalkerRun's) is now WalkerRun's measured 1,155 s plus 10%;
# it took 1,082 s (962 s of training, 100 s of compile; 2026-12-22e). PPO HopperHop seed 1 took
# 441 s alone (265 s of training, 161 s of compile; 2026-12-22e) against 600; PPO CheetahRun seed
# 2 293 s alone (127 s of training, 152 s of compile; 2026-12-24) against the default 600 (330
# now); PPO CartpoleSwingup 64 s of training after 61 and 69 s compiles (2026-12-21c; 250 here)
EST=${EST:-"ppo_playground:FingerSpin=280 ppo_playground:WalkerRun=450 ppo_playground:HopperHop=600
  ppo_playground:CheetahRun=330 ppo_playground:CartpoleSwingup=250
  td3_playground:CartpoleSwingup=720 td3_playground:CheetahRun=770 td3_playground:FingerSpin=830
  td3_playground:WalkerRun=1020 td3_playground:HopperHop=1020 td3_playground=1020
  td3_playground:CartpoleSwingup:2=759 td3_playground:CheetahRun:2=867 td3_playground:FingerSpin:2=999
  td3_playground:WalkerRun:2=1408 td3_playground:HopperHop:2=1270"}
STEPS=${STEPS:-49152000}
est_base() {  # est_base ALG TASK N: the table's estimate for a run of N seeds: ALG:TASK:N, else
  # ALG:TASK, else ALG (for N > 1 these two times N), else 600 s
  local key kv n=${3:-1} k
  for key in "$1:$2:$n" "$1:$2" "$1"; do
    for kv in $EST; do
      if [ "${kv%%=*}" = "$key" ]; then k=1; [ "$key" != "$1:$2:$n" ] && k=$n; echo $((${kv#*=} * k)); return; fi
    done
  done; echo $((600 * n))
}
est_of() {  # est_of ALG TASK N: est_base times 1.1 x the largest measured/table ratio so far of the
  # algorithm's runs of N seeds (ratios are kept apart by N: the pairs' estimates are tighter)
  local m=MAXR_$1_${3:-1}; local r=${!m:-}; [ -n "$r" ] && r=$((r * 110 / 100)) || r=100
  echo $(($(est_base "$1" "$2" "${3:-1}") * r / 100))
}
for item in $QUEUE; do
  IFS=: read -r alg task seed <<< "$item"
  d="$R/baselines/$alg/$task/s$seed"
  [ -f "$d/summary.json" ] && continue
  seeds="seed=$seed"; pair=${seed#*-}; n=1
  if [ "$pair" != "$seed" ]; then  # a seed pair A-B: seeds A..B vmapped in one run (num_seeds)
    a=${seed%-*}; n=$((pair - a + 1)); seeds="seed=$a num_seeds=$n"; done1=""
    for ((k = a; k <= pair; k++)); do [ -f "$R/baselines/$alg/$task/s$k/summary.json" ] && done1="$done1 s$k"; done
    if [ -n "$done1" ]; then echo "-- $item skipped: seed(s)$done1 finished on their own already"; continue; fi
  fi
  e=$(est_of "$alg" "$task" "$n"); left=$((DEADLINE - $(date +%s)))
  if [ "$e" -gt "$left" ]; then echo "-- $item skipped: about ${e}s needed, ${left}s left"; continue; fi
  case $alg in
    ppo_playground) b="ppo.num_timesteps=$STEPS ppo.num_evals=11 ppo.num_resets_per_eval=5" ;;
    *) b="alg.total_timesteps=$STEPS num_evals=20" ;;
  esac
  echo "== $item $(date -u +%H:%M:%S) (about ${e}s, ${left}s left)"; t0=$(date +%s)
  # shellcheck disable=SC2086  # b's words are separate overrides
  python3 "purejaxql/$alg.py" env="$task" $seeds $b env.impl=jax hydra.run.dir="$d" \
    > "$R/baselines/logs/${alg}_${task}_s$seed.log" 2>&1
  s=$?; t=$(($(date +%s) - t0)); echo "$item exit=$s ${t}s estimate=${e}s" >> "$R/times.txt"
  if [ $s = 0 ]; then  # the algorithm's largest measured/table ratio so far, in percent
    m=MAXR_${alg}_$n; p=$((t * 100 / $(est_base "$alg" "$task" "$n"))); [ $p -gt "${!m:-0}" ] && printf -v "$m" %s "$p"
  fi
done
echo "queue done $(date -u +%H:%M:%S)"
