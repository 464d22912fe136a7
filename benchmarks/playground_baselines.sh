#!/usr/bin/env bash
# PQN vs Playground's Brax PPO vs TD3 on DM Control tasks at equal env steps, 2 seeds each,
# each algorithm with its preset (config/playground, playground_ppo, playground_td3); then
# purejaxql.compare's report over all runs (--late 3).
#
#   bash benchmarks/playground_baselines.sh OUT_DIR [extra Hydra overrides for every run]
#
# Runs go to OUT_DIR/<algorithm>/<task>/s<seed>/ (the usual run directory), each run's console
# output to OUT_DIR/logs/<algorithm>_<task>_s<seed>.log, the report to OUT_DIR/report/. PQN
# (VMAP) trains all seeds vmapped in one run, OUT_DIR/pqn_playground/<task>/s0-1/ (num_seeds=2:
# one compile, both seeds on the GPU at once, so its curves against wall-clock show the time of
# both seeds together); PPO and TD3 take one seed per run. The runs
# go one after another (clean wall-clock for the curves against time), task by task with all
# algorithms and seeds, so a session that stops early still holds complete comparisons; a
# run whose summary.json exists is skipped, so calling the script again on the same OUT_DIR
# (or on one holding the finished runs' small files, brought back from another machine) goes on
# with the rest. An unfinished run starts again from the beginning: each is a fresh process.
# Environment: TASKS, ALGS, SEEDS ("0 1"), STEPS (49152000: whole evaluation intervals for all
# three), VMAP ("pqn_playground"; the algorithms whose seeds are vmapped in one run, which needs
# consecutive SEEDS; "" gives every seed its own run), NUM_EVALS (20, PQN's and TD3's evaluations), PPO_EVALS and PPO_RESETS (11 and 5, Brax's
# num_evals and num_resets_per_eval), PYTHON (python3), EXTRA_<algorithm> (more
# overrides for that algorithm's runs only, e.g. EXTRA_ppo_playground="ppo.num_envs=256");
# REPORT_ONLY=1 only rebuilds the report.
set -uo pipefail
out=${1:?usage: bash benchmarks/playground_baselines.sh OUT_DIR [Hydra overrides...]}
shift
TASKS=${TASKS:-"CheetahRun WalkerRun CartpoleSwingup HopperHop FingerSpin"}
ALGS=${ALGS:-"pqn_playground ppo_playground td3_playground"}
SEEDS=${SEEDS:-"0 1"}
VMAP=${VMAP-"pqn_playground"}
STEPS=${STEPS:-49152000}
PYTHON=${PYTHON:-python3}
NUM_EVALS=${NUM_EVALS:-20}; PPO_EVALS=${PPO_EVALS:-11}; PPO_RESETS=${PPO_RESETS:-5}
mkdir -p "$out/logs" && out=$(cd "$out" && pwd)  # absolute, before moving to the repository root
cd "$(dirname "$0")/.."

budget() {  # the Hydra overrides that set one algorithm's env-step budget
  case $1 in
    ppo_playground) echo "ppo.num_timesteps=$STEPS ppo.num_evals=$PPO_EVALS ppo.num_resets_per_eval=$PPO_RESETS" ;;
    *) echo "alg.total_timesteps=$STEPS num_evals=$NUM_EVALS" ;;
  esac
}

if [ "${REPORT_ONLY:-0}" != 1 ]; then
  read -r -a seeds <<< "$SEEDS"
  for seed in "${seeds[@]}"; do
    [[ $seed =~ ^(0|[1-9][0-9]*)$ ]] || { echo "SEEDS must be non-negative integers, got '$seed'."; exit 2; }
  done
  [ ${#seeds[@]} -gt 0 ] || { echo "SEEDS is empty: give at least one seed, e.g. SEEDS=\"0 1\"."; exit 2; }
  vmapped() { [[ " $VMAP " == *" $1 "* ]]; }  # are this algorithm's seeds vmapped in one run?
  any_vmapped=0; for alg in $ALGS; do vmapped "$alg" && any_vmapped=1; done
  if [ $any_vmapped = 1 ] && [ "${seeds[*]}" != "$(seq -s ' ' "${seeds[0]}" $((seeds[0] + ${#seeds[@]} - 1)))" ]; then
    echo "SEEDS ($SEEDS) must be consecutive integers for the algorithms in VMAP ($VMAP), whose run with seed=s num_seeds=n trains s..s+n-1; set VMAP=\"\" to run each seed on its own."
    exit 2
  fi
  for task in $TASKS; do
    for alg in $ALGS; do
      for seed in "${seeds[@]}"; do
        if vmapped "$alg"; then  # all seeds in one run, at the first seed's turn
          [ "$seed" = "${seeds[0]}" ] || continue
          n=${#seeds[@]}; name="s$seed"; [ "$n" -gt 1 ] && name="s$seed-${seeds[n-1]}"
          seeds_arg="num_seeds=$n"
        else
          name="s$seed"; seeds_arg=""
        fi
        dir="$out/$alg/$task/$name"
        if [ -f "$dir/summary.json" ]; then echo "== $alg $task $name: done before, skipped"; continue; fi
        log="$out/logs/${alg}_${task}_${name}.log"
        echo "== $alg $task $name ($(date +%H:%M:%S))"
        extra="EXTRA_$alg"
        # shellcheck disable=SC2046,SC2086  # budget's, seeds_arg's and EXTRA's words are separate overrides
        "$PYTHON" "purejaxql/$alg.py" env="$task" seed="$seed" $seeds_arg $(budget "$alg") ${!extra:-} \
          hydra.run.dir="$dir" "$@" > "$log" 2>&1
        status=$?
        grep -a -E "^Compiled|^Final|Error|error" "$log" | tail -n 3
        [ $status -eq 0 ] || echo "!! $alg $task $name exited with status $status (see $log)"
      done
    done
  done
fi

# Label every algorithm's folder, so the grouping does not depend on how OUT_DIR is named.
dirs=(); labels=()
for alg in $ALGS; do
  [ -d "$out/$alg" ] && dirs+=("$out/$alg") && labels+=(--label "$out/$alg=$alg")
done
[ ${#dirs[@]} -gt 0 ] || { echo "no run directories in $out"; exit 1; }
"$PYTHON" -m purejaxql.compare "${dirs[@]}" "${labels[@]}" --late 3 --out "$out/report"
