#!/usr/bin/env bash
# source .dr/warp.sh RUNS: the 4th call of the warp staging (../shared/device/README.md; calls 1-3
# copied .whl/*.whl, .wpa/*, .wpb/* into /root/stage), carry [".wpc", ".dr"]. Installs everything
# staged into /tmp/site, checks that warp imports, then in the background, the GPU to itself:
# the speed table with impl jax and warp (raw stepping and end-to-end PQN training, the same
# three tasks and sizes as go9.sh; off by default since it ran on 2026-12-21, BENCH=1 runs it),
# then with RAW=1 raw stepping alone (WalkerRun and CheetahRun, impl jax and warp, uniform and
# noise actions, the env built as in training since the 39th session: about 2 minutes), and
# after it the driver NEXT (go7.sh by default since the 39th session; go12.sh, the impl-warp 5e7 runs, ran then;
# NEXT="" runs none).
# Sourced, so the exports stay in the call's shell; follow it with: bash .dr/wait.sh RUNS 540 $OUT
R=$1; mkdir -p "$R"
cp .wpc/part* /root/stage/ && cat /root/stage/part0* > "/root/stage/$(cat .wpc/NAME)" && rm /root/stage/part0* \
  && python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site /root/stage/*.whl
export PYTHONPATH=/tmp/site:$PWD XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
python3 -c "import warp, mujoco_playground; print('warp', warp.__version__)" > "$R/warp_check.txt" 2>&1
cat "$R/warp_check.txt"
setsid nohup bash -c "
date -u; nvidia-smi -L
[ '${BENCH:-0}' = 1 ] && python3 benchmarks/playground_speed.py --tasks CheetahRun CartpoleSwingup WalkerRun --impls jax warp --num-envs 1024 --steps 100 --e2e-impl warp jax --e2e-updates 40 --e2e-seeds 2 --out '$R/bench.json' 2>&1 | grep -v 'solver iterations\|To disable the print\|linesearch iter\|^Module' > '$R/bench.log'
date -u
[ '${RAW:-0}' = 1 ] && python3 benchmarks/playground_speed.py --tasks WalkerRun CheetahRun --impls jax warp --actions uniform noise --num-envs 1024 --steps 100 --e2e-updates 0 --out '$R/raw.json' > '$R/raw.log' 2>&1
date -u
[ -n '${NEXT-go7.sh}' ] && bash .dr/${NEXT-go7.sh} '$R'
date -u
" > "$R/warp.txt" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
