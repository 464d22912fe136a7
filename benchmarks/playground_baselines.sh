#!/usr/bin/env bash
# PQN vs Playground's Brax PPO vs TD3 on DM Control tasks at equal env steps, one seed per run,
# each algorithm with its preset (config/playground, playground_ppo, playground_td3); then
# purejaxql.compare's report over all runs (--late 3).
#
#   bash benchmarks/playground_baselines.sh OUT_DIR [extra Hydra overrides for every run]
#
# Runs go to OUT_DIR/<algorithm>/<task>/s<seed>/ (the usual run directory), each run's console
# output to OUT_DIR/logs/<algorithm>_<task>_s<seed>.log, the report to OUT_DIR/report/. The runs
# go one after another (clean wall-clock for the curves against time), seed by seed, task by
# task with all algorithms, so a session that stops early still holds complete comparisons; a
# run whose summary.json exists is skipped, so calling the script again on the same OUT_DIR
# (or on one holding the finished runs' small files, brought back from another machine) goes on
# with the rest. An unfinished run starts again from the beginning: each is a fresh process.
# Environment: TASKS, ALGS, SEEDS ("0 1"), STEPS (49152000: whole evaluation intervals for all
# three), NUM_EVALS (20, PQN's and TD3's evaluations), PPO_EVALS and PPO_RESETS (11 and 5, Brax's
# num_evals and num_resets_per_eval), PYTHON (python3), EXTRA_<algorithm> (more
# overrides for that algorithm's runs only, e.g. EXTRA_ppo_playground="ppo.num_envs=256");
# REPORT_ONLY=1 only rebuilds the report.
set -uo pipefail
out=${1:?usage: bash benchmarks/playground_baselines.sh OUT_DIR [Hydra overrides...]}
shift
TASKS=${TASKS:-"CheetahRun WalkerRun CartpoleSwingup HopperHop FingerSpin"}
ALGS=${ALGS:-"pqn_playground ppo_playground td3_playground"}
SEEDS=${SEEDS:-"0 1"}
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
  for seed in $SEEDS; do
    for task in $TASKS; do
      for alg in $ALGS; do
        dir="$out/$alg/$task/s$seed"
        if [ -f "$dir/summary.json" ]; then echo "== $alg $task seed $seed: done before, skipped"; continue; fi
        log="$out/logs/${alg}_${task}_s${seed}.log"
        echo "== $alg $task seed $seed ($(date +%H:%M:%S))"
        extra="EXTRA_$alg"
        # shellcheck disable=SC2046,SC2086  # budget's and EXTRA's words are separate overrides
        "$PYTHON" "purejaxql/$alg.py" env="$task" seed="$seed" $(budget "$alg") ${!extra:-} \
          hydra.run.dir="$dir" "$@" > "$log" 2>&1
        status=$?
        grep -a -E "^Compiled|^Final|Error|error" "$log" | tail -n 3
        [ $status -eq 0 ] || echo "!! $alg $task seed $seed exited with status $status (see $log)"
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
