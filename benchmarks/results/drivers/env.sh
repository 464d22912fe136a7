# source .dr/env.sh: install the carried wheels into /tmp/site (once per machine) and set the environment
[ -d /tmp/site/mujoco_playground ] || python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
