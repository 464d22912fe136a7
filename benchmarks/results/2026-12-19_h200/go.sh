#!/usr/bin/env bash
# launch the session's GPU runs in the background: bash .dr/go.sh RUNS
set -u
R=$1; mkdir -p "$R"
PS=${PS:-50000000}; NE=${NE:-20}; PONG=${PONG:-3000000}; NL=${NL:-30}; BRK=${BRK:-10000000}; PAIR=${PAIR:-400000}; THR=${THR:-14}; XPG=${XPG:-}; XAT=${XAT:-}
(date -u; nvidia-smi -L; nproc; python3 -c "
import jax, jaxlib, mujoco, mujoco_playground, brax, envpool, flax, optax, gymnax
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','envpool','flax','optax','gymnax']}); print(jax.devices())") > "$R/card.txt" 2>&1
for t in ${PT:-CheetahRun}; do
  setsid nohup python3 purejaxql/pqn_playground.py env=$t env.impl=jax num_seeds=2 num_evals=$NE alg.total_timesteps=$PS $XPG \
    hydra.run.dir="$R/$t" > "$R/$t.log" 2>&1 < /dev/null &
done
setsid nohup bash -c "
python3 purejaxql/pqn_atari.py env=Pong-v5 alg.total_timesteps=$PONG num_logs=$NL env_threads=$THR $XAT hydra.run.dir='$R/Pong' > '$R/Pong.log' 2>&1
while pgrep -f '^python3 purejaxql/pqn_playground' > /dev/null; do sleep 5; done; date -u
python3 benchmarks/simplified_speed.py --pairs atari --extra alg.total_timesteps=$PAIR env_threads=$THR $XAT --out '$R/simple_atari.json' --logs '$R/pairlogs' --keep '$R/pair' > '$R/pair.log' 2>&1
date -u
python3 purejaxql/pqn_atari.py env=Breakout-v5 alg.total_timesteps=$BRK num_logs=40 env_threads=$THR $XAT hydra.run.dir='$R/Breakout' > '$R/Breakout.log' 2>&1
" > "$R/atari.log" 2>&1 < /dev/null &
sleep 1; echo "launched in $R"
