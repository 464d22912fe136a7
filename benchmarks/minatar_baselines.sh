#!/usr/bin/env bash
# PQN vs Double DQN vs PPO on gymnax's four MinAtar games, each algorithm with its preset
# (config/pqn_minatar.yaml, dqn_minatar.yaml, ppo_minatar.yaml), 2 seeds vmapped in one jit,
# 1e7 env steps per seed; then purejaxql.compare's report over all runs.
#
#   bash benchmarks/minatar_baselines.sh OUT_DIR [extra Hydra overrides for every run]
#
# Runs go to OUT_DIR/<algorithm>/<game>/ (the usual run directory), each run's console output
# to OUT_DIR/logs/<algorithm>_<game>.log, the report to OUT_DIR/report/ (report.md and
# curves_<game>.png). The runs go one after another (clean wall-clock for the curves vs time),
# game by game with all three algorithms, so a session that stops early still holds complete
# comparisons for the first games; a run whose summary.json exists is skipped and an
# interrupted pqn_minatar run continues from its checkpoint, so calling the script again resumes.
# Environment: GAMES, ALGS, SEEDS (2), STEPS (1e7), PYTHON (python3);
# REPORT_ONLY=1 only rebuilds the report.
set -uo pipefail
out=${1:?usage: bash benchmarks/minatar_baselines.sh OUT_DIR [Hydra overrides...]}
shift
GAMES=${GAMES:-"Breakout-MinAtar Asterix-MinAtar Freeway-MinAtar SpaceInvaders-MinAtar"}
ALGS=${ALGS:-"pqn_minatar dqn_minatar ppo_minatar"}
SEEDS=${SEEDS:-2}
STEPS=${STEPS:-10000000}
PYTHON=${PYTHON:-python3}
mkdir -p "$out/logs" && out=$(cd "$out" && pwd)  # absolute, before moving to the repository root
cd "$(dirname "$0")/.."

if [ "${REPORT_ONLY:-0}" != 1 ]; then
  for game in $GAMES; do
    for alg in $ALGS; do
      dir="$out/$alg/$game"
      if [ -f "$dir/summary.json" ]; then echo "== $alg $game: done before, skipped"; continue; fi
      resume=(); [ -f "$dir/checkpoint.safetensors" ] && resume=(resume=true)  # pqn_minatar's
      echo "== $alg $game ($(date +%H:%M:%S))${resume:+ resumed}"
      "$PYTHON" "purejaxql/$alg.py" env="$game" num_seeds="$SEEDS" alg.total_timesteps="$STEPS" \
        hydra.run.dir="$dir" "${resume[@]}" "$@" >> "$out/logs/${alg}_${game}.log" 2>&1
      status=$?
      grep -a -E "^Compiled|^Final|Error|error" "$out/logs/${alg}_${game}.log" | tail -n 3
      [ $status -eq 0 ] || echo "!! $alg $game exited with status $status (see $out/logs/${alg}_${game}.log)"
    done
  done
fi

# Label every algorithm's folder, so the grouping does not depend on how OUT_DIR is named.
dirs=(); labels=()
for alg in $ALGS; do
  [ -d "$out/$alg" ] && dirs+=("$out/$alg") && labels+=(--label "$out/$alg=$alg")
done
[ ${#dirs[@]} -gt 0 ] || { echo "no run directories in $out"; exit 1; }
"$PYTHON" -m purejaxql.compare "${dirs[@]}" "${labels[@]}" --out "$out/report"
