"""Runs short trainings on several virtual CPU devices for tests/test_parallel.py, in its own
process because the device count is fixed when JAX starts:

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/parallel_worker.py IN.json OUT.npz

IN.json: {"script": "pqn_minatar" | "pqn_playground", "runs": {name: config}}. For each run,
OUT.npz gets <name>/metric/<key> (metrics [chunks, seeds]), <name>/param/<i> (final parameter
leaves) and <name>/replicas_equal (1 if every device holds identical parameters). With
"randomised": true (pqn_playground), each run trains on its own Playground task with a toy
domain randomiser and 50-step episodes instead of the cheap Pendulum, and OUT.npz also gets
<name>/model_keys and <name>/obs (each env's model key and its observation at the end)."""

import importlib
import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(spec_path, out_path):
    spec = json.loads(Path(spec_path).read_text())
    module = importlib.import_module(f"purejaxql.{spec['script']}")
    out = {"device_count": np.asarray(jax.device_count())}
    randomised = spec.get("randomised", False)
    if randomised:
        from envs import pole_mass_randomizer

        load = module.load_playground  # episodes of 50 steps keep the evaluations cheap
        module.load_playground = lambda *a: (load(*a)[0], 50, pole_mass_randomizer)
    for name, config in spec["runs"].items():
        kwargs = {}
        if spec["script"] == "pqn_playground" and not randomised:
            from envs import GymnaxPendulum  # the cheap Pendulum behind Playground's interface

            kwargs = dict(env=GymnaxPendulum(), episode_length=200)
        train = module.make_train(config, **kwargs)
        ts, metrics = jax.jit(train)(config["seed"])
        if randomised:  # each env's model key (fixed for the run) and its last observation
            out[f"{name}/model_keys"] = np.asarray(ts.env_state.model_keys)
            out[f"{name}/obs"] = np.asarray(ts.env_state.inner.obs)
        for key, value in metrics.items():
            out[f"{name}/metric/{key}"] = np.asarray(value)
        if spec["script"] == "pqn_playground":  # both networks and the normaliser statistics
            leaves = jax.tree.leaves((ts.actor_params, ts.critic_params, ts.obs_stats,
                                      ts.reward_stats))
        else:
            leaves = jax.tree.leaves(ts.params)
        for i, leaf in enumerate(leaves):
            out[f"{name}/param/{i}"] = np.asarray(leaf)
        shards = [[np.asarray(s.data) for s in leaf.addressable_shards] for leaf in leaves]
        equal = all(np.array_equal(s[0], t) for s in shards for t in s[1:]
                    if s[0].shape == t.shape)
        out[f"{name}/replicas_equal"] = np.asarray(int(equal))
        out[f"{name}/num_shards"] = np.asarray(len(leaves[0].addressable_shards))
    np.savez(out_path, **out)


if __name__ == "__main__":
    main(*sys.argv[1:3])
