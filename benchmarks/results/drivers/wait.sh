#!/usr/bin/env bash
# bash .dr/wait.sh RUNS SECONDS OUT: wait (until no run is left), snapshotting the runs' small files into OUT/runs.tgz
# and their final parameter files under 4 MB (no checkpoints) into OUT/params.tgz every minute
set -u
R=$1; S=$2; O=$3; end=$((SECONDS + S)); last=0
snap() { (cd "$R" && tar czf "$O/runs.tgz" $(find . \( -name '*.csv' -o -name '*.json' -o -name '*.yaml' -o -name '*.log' -o -name '*.txt' -o -name '*.md' -o -name '*.png' \) -size -4M | grep -v -i checkpoint))
  # final parameter files apart (a file over 16 MiB would not come back: runs.tgz must stay small)
  (cd "$R" && p=$(find . -name 'params_seed*.safetensors' -size -4M) && [ -n "$p" ] && tar czf "$O/params.tgz" $p); }
while [ $SECONDS -lt $end ]; do
  sleep 10
  if [ $((SECONDS - last)) -ge 60 ]; then snap; last=$SECONDS; fi
  # unanchored, so the launchers' wrapper shells count too (a chain such as warp.sh's speed table
  # then go11.sh has a moment with no python3 running); the device call's own shell holds this
  # script's name (and maybe the patterns): leave it out
  pgrep -af "python3 (purejaxql|benchmarks)/|minatar_baselines.sh|playground_baselines.sh|go13.sh .*--queue" | grep -v "wait\.sh" | grep -q . || { echo "all runs finished"; break; }
done
for f in "$R"/*.log "$R"/minatar_baselines/logs/*.log "$R"/abl/*.log "$R"/warp5e7/*.log "$R"/baselines/logs/*.log; do echo "$(basename "$f"): $(grep -a 'env steps\|Final\|Error\|error\|Traceback\|Warning' "$f" | tail -n 1 | cut -c1-300)"; done
nvidia-smi --query-gpu=name,utilization.gpu,memory.used --format=csv 2>/dev/null
snap; ls -la "$O"
