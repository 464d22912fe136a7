#!/usr/bin/env bash
# bash .dr/probe.sh OUT SECONDS: TD3 CheetahRun 1e7 speed probe (2 seeds vmapped), the log and run dir into OUT
O=$1; S=$2
(date -u; nvidia-smi -L; python3 -c "
from importlib.metadata import version as v
print({p: v(p) for p in ['jax','jaxlib','mujoco','mujoco-mjx','playground','brax','flax','optax','flashbax','chex']})") > $O/card.txt 2>&1
timeout $S python3 purejaxql/td3_playground.py env=CheetahRun env.impl=jax num_seeds=2 alg.total_timesteps=10000000 num_evals=10 hydra.run.dir=/tmp/td3probe 2>&1 | tee $O/td3probe.log
nvidia-smi --query-gpu=name,utilization.gpu,memory.used --format=csv >> $O/card.txt 2>&1
cd /tmp/td3probe 2>/dev/null && tar czf $O/td3probe.tgz $(ls | grep -v -i checkpoint)
ls -la $O
