"""Tests of purejaxql/ppo_playground.py (Playground's tuned Brax PPO): the jax compatibility
shim against the old jax semantics, the hyperparameters against Playground's, config errors, the
run directory and its grouping by purejaxql.compare, learning on a cheap env, and one real DM
Control task end to end."""

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import ROOT
from mujoco_playground._src.mjx_env import State

from purejaxql import compare
from purejaxql import ppo_playground as ppo

PQN_COLUMNS = ["seed", "update", "env_steps", "wall_time", "eval_return"]  # what compare.py reads


def compose(overrides=()):
    """ppo_playground's Hydra config, composed as the command line would, as a plain dict."""
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(ROOT / "config" / "playground_ppo"), version_base="1.3"):
        cfg = hydra_compose(config_name="ppo_playground", overrides=list(overrides))
    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("hydra", None)
    return config


class Pendulum:
    """gym's Pendulum-v1 in pure JAX behind the interface Brax's ppo.train and Playground's
    training wrapper expect: reset(rng)/step(state, action) on one env, states are Playground
    States updated with `replace` (so the wrappers' info/metrics survive), observation_size and
    action_size. Actions in [-1, 1] scale to torques in [-2, 2]; never terminates (time limit:
    the trainer's episode_length). Optimal returns are about -150, random ones about -1200."""

    action_size = 1
    observation_size = 3

    def __init__(self, nan_reward=False):
        self.nan_reward = nan_reward

    @staticmethod
    def _obs(th, thdot):
        return jnp.stack([jnp.cos(th), jnp.sin(th), thdot])

    def reset(self, rng):
        th, thdot = jax.random.uniform(rng, (2,), minval=jnp.array([-jnp.pi, -1.0]),
                                       maxval=jnp.array([jnp.pi, 1.0]))
        return State(data=jnp.stack([th, thdot]), obs=self._obs(th, thdot), reward=jnp.zeros(()),
                     done=jnp.zeros(()), metrics={}, info={})

    def step(self, state, action):
        th, thdot = state.data[0], state.data[1]
        u = 2.0 * jnp.clip(action[0], -1.0, 1.0)
        angle = (th + jnp.pi) % (2 * jnp.pi) - jnp.pi
        reward = -(angle**2 + 0.1 * thdot**2 + 0.001 * u**2)
        if self.nan_reward:
            reward = reward * jnp.nan
        thdot = jnp.clip(thdot + (3 * 10.0 / 2 * jnp.sin(th) + 3.0 * u) * 0.05, -8.0, 8.0)
        th = th + thdot * 0.05
        return state.replace(data=jnp.stack([th, thdot]), obs=self._obs(th, thdot), reward=reward)


def random_policy_return(env, episodes=64, length=200):
    keys = jax.random.split(jax.random.PRNGKey(123), episodes)
    state = jax.vmap(env.reset)(keys)

    def step(carry, key):
        state, ret = carry
        action = jax.random.uniform(key, (episodes, env.action_size), minval=-1, maxval=1)
        state = jax.vmap(env.step)(state, action)
        return (state, ret + state.reward), None

    (_, ret), _ = jax.lax.scan(step, (state, jnp.zeros(episodes)),
                               jax.random.split(jax.random.PRNGKey(7), length))
    return float(ret.mean())


PENDULUM = dict(episode_length=200, num_envs=256, batch_size=256, num_minibatches=8,
                unroll_length=32, num_updates_per_batch=10, discounting=0.9, learning_rate=1e-3,
                entropy_cost=0, reward_scaling=0.1, normalize_observations="true",
                num_eval_envs=64, deterministic_eval="true")
TINY = dict(num_envs=32, batch_size=32, num_minibatches=4, unroll_length=8,
            num_updates_per_batch=2, num_eval_envs=8)  # 1024 env steps per training step


def pendulum_config(*overrides, net=64, **ppo_values):
    """Config for the test Pendulum: Brax's defaults, PENDULUM, then `ppo_values`."""
    values = {**PENDULUM, **ppo_values}
    return compose(["env.name=Pendulum", *[f"ppo.{k}={v}" for k, v in values.items()],
                    f"ppo.network_factory.policy_hidden_layer_sizes=[{net},{net}]",
                    f"ppo.network_factory.value_hidden_layer_sizes=[{net},{net}]", *overrides])


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------------------------------
# The jax compatibility shim
# ---------------------------------------------------------------------------------------------


def _tree():
    return {"w": jnp.arange(6.0).reshape(2, 3), "count": jnp.asarray(3, jnp.int32),
            "flag": np.array([True, False]), "step": 0.5,
            "nested": (np.arange(4, dtype=np.uint32), jnp.ones((1,), jnp.bfloat16))}


def test_device_put_replicated_stacks_one_copy_per_device():
    devices = jax.local_devices()
    tree = _tree()
    out = ppo.device_put_replicated(tree, devices)
    assert jax.tree.structure(out) == jax.tree.structure(tree)
    for leaf, got in zip(jax.tree.leaves(tree), jax.tree.leaves(out)):
        want = np.stack([np.asarray(leaf)] * len(devices))
        assert got.shape == (len(devices),) + np.shape(leaf)
        assert got.dtype == jnp.asarray(leaf).dtype
        np.testing.assert_array_equal(np.asarray(got), want)
        assert [s.device for s in got.addressable_shards] == devices  # copy i on device i
        assert all(s.data.shape == (1,) + np.shape(leaf) for s in got.addressable_shards)
    with pytest.raises(ValueError):
        ppo.device_put_replicated(tree, [])


def test_device_put_replicated_matches_jax_own_implementation():
    """jax 0.10 dropped the public name but still ships the function in jax._src.api."""
    from jax._src import api

    if not hasattr(api, "device_put_replicated"):
        pytest.skip("this jax no longer ships device_put_replicated at all")
    devices = jax.local_devices()
    for leaf, got, ref in zip(jax.tree.leaves(_tree()),
                              jax.tree.leaves(ppo.device_put_replicated(_tree(), devices)),
                              jax.tree.leaves(api.device_put_replicated(_tree(), devices))):
        assert (got.shape, got.dtype) == (ref.shape, ref.dtype), leaf
        np.testing.assert_array_equal(np.asarray(got), np.asarray(ref))
        # same devices and layout (leading axis split over a one-axis mesh); only the mesh
        # axis name differs on purpose ('i', Brax's pmap axis: see the shim's docstring)
        assert got.sharding.is_equivalent_to(ref.sharding, got.ndim)
        assert list(got.sharding.mesh.devices) == list(ref.sharding.mesh.devices)
        assert got.sharding.spec[0] == got.sharding.mesh.axis_names[0] == "i"


def test_shim_is_installed_only_where_missing(monkeypatch):
    monkeypatch.delattr(jax, "device_put_replicated", raising=False)
    assert ppo.install_jax_shims() == ["jax.device_put_replicated"]
    assert jax.device_put_replicated is ppo.device_put_replicated
    sentinel = object()
    monkeypatch.setattr(jax, "device_put_replicated", sentinel, raising=False)
    assert ppo.install_jax_shims() == []
    assert jax.device_put_replicated is sentinel


def test_device_put_replicated_on_two_devices_feeds_pmap():
    """Two (forced) CPU devices in a fresh process: the shim's copies sit one per device, equal
    jax's own implementation, and pmap over Brax's axis name consumes them."""
    script = textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        from jax._src import api
        from purejaxql.ppo_playground import device_put_replicated
        devices = jax.local_devices()
        assert len(devices) == 2, devices
        x = {"a": jnp.arange(3.0), "b": jnp.asarray(2, jnp.int32)}
        y = device_put_replicated(x, devices)
        ref = api.device_put_replicated(x, devices)
        for got, want in zip(jax.tree.leaves(y), jax.tree.leaves(ref)):
            assert got.shape == want.shape and got.dtype == want.dtype
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
            assert [s.device for s in got.addressable_shards] == devices
        out = jax.pmap(lambda t: jax.lax.psum(t["a"] * t["b"], "i"), axis_name="i")(y)
        np.testing.assert_allclose(np.asarray(out), np.stack([np.arange(3.0) * 4] * 2))
        print("ok")
    """)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-2000:]


# ---------------------------------------------------------------------------------------------
# Hyperparameters and config
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["CheetahRun", "FingerSpin", "WalkerRun",
                                  "Go1JoystickFlatTerrain", "PandaPickCube"])
def test_hyperparameters_are_playgrounds(task):
    from mujoco_playground.config import (dm_control_suite_params, locomotion_params,
                                          manipulation_params)

    domain = ppo.playground_domains()[task]
    module = {"dm_control": dm_control_suite_params, "locomotion": locomotion_params,
              "manipulation": manipulation_params}[domain]
    tuned = module.brax_ppo_config(task).to_dict()
    config = compose([f"env={task}"])
    resolved, source, overridden = ppo.resolve_ppo(config, domain)
    assert overridden == [] and source == f"mujoco_playground.config.{module.__name__.split('.')[-1]}.brax_ppo_config('{task}')"
    brax = ppo.brax_defaults()
    for key, value in resolved.items():
        if key == "network_factory":
            continue
        want = tuned[key] if key in tuned else brax[key]
        assert value == want, (key, value, want)
    for key, value in resolved["network_factory"].items():
        net = tuned.get("network_factory", {})
        want = net[key] if key in net else brax["network_factory"][key]
        assert value == (list(want) if isinstance(want, tuple) else want), key
    if task == "CheetahRun":  # spot checks against the published DM Control values
        assert (resolved["num_timesteps"], resolved["num_envs"], resolved["batch_size"],
                resolved["unroll_length"], resolved["discounting"], resolved["learning_rate"],
                resolved["reward_scaling"], resolved["gae_lambda"]) == (
                    60_000_000, 2048, 1024, 30, 0.995, 1e-3, 10.0, 0.95)
    if task == "FingerSpin":
        assert resolved["discounting"] == 0.95
    if task == "WalkerRun":
        assert resolved["num_timesteps"] == 100_000_000


def test_command_line_overrides_win_and_are_recorded():
    config = compose(["env=CheetahRun", "ppo.learning_rate=3e-4", "ppo.num_timesteps=5e7",
                      "ppo.network_factory.policy_hidden_layer_sizes=[64,64]"])
    resolved, _, overridden = ppo.resolve_ppo(config, "dm_control")
    assert resolved["learning_rate"] == 3e-4 and resolved["num_timesteps"] == 50_000_000
    assert resolved["network_factory"]["policy_hidden_layer_sizes"] == [64, 64]
    assert resolved["network_factory"]["value_hidden_layer_sizes"] == [256] * 5  # Brax default
    assert resolved["discounting"] == 0.995  # untouched Playground value
    assert set(overridden) == {"learning_rate", "num_timesteps",
                               "network_factory.policy_hidden_layer_sizes"}


def test_brax_schedule_rounds_like_brax():
    base = dict(batch_size=1024, unroll_length=30, num_minibatches=32, action_repeat=1,
                num_evals=10, num_resets_per_eval=10, num_timesteps=60_000_000)
    # Playground's DM Control preset really runs 9 x 10 training steps of 983,040 env steps
    assert ppo.brax_schedule(base)["env_steps"] == 90 * 983_040
    # the budget used for PQN-vs-PPO comparisons: exactly 50 training steps
    assert ppo.brax_schedule({**base, "num_timesteps": 49_152_000, "num_evals": 11,
                              "num_resets_per_eval": 5})["env_steps"] == 49_152_000


def test_every_playground_task_has_a_ppo_config_and_the_same_task_file_as_pqn():
    for task, domain in ppo.playground_domains().items():
        assert ppo.playground_ppo_params(task, domain)["num_timesteps"] > 0, task
        mine = yaml.safe_load((ROOT / "config/playground_ppo/env" / f"{task}.yaml").read_text())
        pqn = yaml.safe_load((ROOT / "config/playground/env" / f"{task}.yaml").read_text())
        assert mine["env"]["name"] == pqn["env"]["name"] == task
        assert mine["env"].get("impl") == pqn["env"].get("impl"), task  # same physics backend


@pytest.mark.parametrize("overrides, message", [
    (["env.name=NoSuchTask"], "Unknown env 'NoSuchTask'"),
    (["ppo.batch_size=100", "ppo.num_envs=48"], "is not divisible by ppo.num_envs"),
    (["ppo.num_envs=0"], "ppo.num_envs must be a positive integer"),
    (["ppo.num_timesteps=-5"], "ppo.num_timesteps must be a positive integer"),
    (["num_seeds=0"], "num_seeds must be a positive integer"),
    (["env.impl=mjx"], "env.impl must be 'jax' or 'warp'"),
    (["+ppo.no_such_key=1"], "ppo.no_such_key is not an argument of Brax's ppo.train"),
])
def test_config_errors_are_one_sentence_before_compiling(overrides, message, tmp_path):
    with pytest.raises(ppo.ConfigError) as e:
        ppo.run(compose(["env=CartpoleBalance"] + overrides), tmp_path)
    assert message in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "metrics.csv").exists()


def test_missing_menagerie_is_one_sentence(tmp_path):
    with pytest.raises(ppo.ConfigError, match="mujoco_menagerie"):
        ppo.run(compose(["env=Go1JoystickFlatTerrain", f"env.menagerie_path={tmp_path}/none"]),
                tmp_path)


# ---------------------------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------------------------


def test_two_seeds_write_the_run_directory_that_compare_groups_as_ppo(tmp_path):
    run_dir = tmp_path / "runs" / "ppo_playground" / "Pendulum" / "x_s5"
    config = pendulum_config("num_seeds=2", "seed=5", net=16, num_timesteps=2048, num_evals=3,
                             **TINY)
    summary = ppo.run(config, run_dir, env=Pendulum())
    assert {p.name for p in run_dir.iterdir()} >= {
        "config.yaml", "metrics.csv", "summary.json", "learning_curve.png",
        "params_seed5.safetensors", "params_seed6.safetensors"}
    rows = read_rows(run_dir / "metrics.csv")
    assert list(rows[0])[:5] == PQN_COLUMNS and list(rows[0]) == ppo.METRIC_FIELDS
    # one row per evaluation point (before training, then 2 more) per seed, seeds in order
    assert [(int(r["seed"]), int(r["env_steps"])) for r in rows] == [
        (s, n) for s in (5, 6) for n in (0, 1024, 2048)]
    assert all(float(r["wall_time"]) >= 0 for r in rows)
    assert summary["env_steps"] == 2048 == ppo.brax_schedule(
        yaml.safe_load((run_dir / "config.yaml").read_text())["ppo"])["env_steps"]
    assert summary["algorithm"] == "ppo_playground" and summary["seeds"] == [5, 6]
    assert len(summary["final_eval_return"]) == 2
    assert summary["final_eval_return"][0] != summary["final_eval_return"][1]  # distinct seeds
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert saved["ppo"]["discounting"] == 0.9 and saved["ppo"]["gae_lambda"] == 0.95  # resolved
    from safetensors.numpy import load_file

    tensors = load_file(str(run_dir / "params_seed6.safetensors"))
    assert any(k.startswith("policy/") for k in tensors)
    assert any(k.startswith("value/") for k in tensors)
    assert tensors["obs_norm/mean"].shape == (3,)
    # the diagnostics: none before training; at the last evaluation those of the saved parameters
    seed6 = [r for r in rows if int(r["seed"]) == 6]
    assert all(np.isnan(float(seed6[0][k])) for k in ppo.DIAGNOSTICS)
    assert all(np.isfinite(float(r[k])) for r in seed6[1:] for k in ppo.DIAGNOSTICS)
    final = {k: float(seed6[-1][k]) for k in ppo.DIAGNOSTICS}
    value = [v.astype(np.float64) for k, v in tensors.items() if k.startswith("value/")]
    np.testing.assert_allclose(final["obs_mean_absmax"], np.abs(tensors["obs_norm/mean"]).max(),
                               rtol=1e-6)
    np.testing.assert_allclose(final["obs_std_max"], tensors["obs_norm/std"].max(), rtol=1e-6)
    np.testing.assert_allclose(final["value_param_norm"], np.sqrt(sum((v ** 2).sum() for v in value)),
                               rtol=1e-6)
    assert final["obs_std_max"] != 1.0  # the normaliser saw data (it starts at std 1)

    # a PQN run of the same task next to it: compare reports two algorithms
    pqn_dir = tmp_path / "runs" / "pqn_playground" / "Pendulum" / "y_s0"
    pqn_dir.mkdir(parents=True)
    (pqn_dir / "config.yaml").write_text(yaml.safe_dump({"env": {"name": "Pendulum"}}))
    (pqn_dir / "metrics.csv").write_text("seed,update,env_steps,wall_time,eval_return\n"
                                         "0,1,1024,1.0,-900\n0,2,2048,2.0,-500\n")
    runs = compare.load_runs([tmp_path / "runs"])
    assert sorted(r["algorithm"] for r in runs) == ["ppo_playground", "pqn_playground"]
    finals = compare.final_returns(runs)
    assert finals["Pendulum", "pqn_playground"].tolist() == [-500.0]
    np.testing.assert_allclose(finals["Pendulum", "ppo_playground"], summary["final_eval_return"])
    # the label comes from the run's own files, wherever the directory is
    moved = tmp_path / "elsewhere"
    run_dir.rename(moved)
    assert compare.load_runs([moved])[0]["algorithm"] == "ppo_playground"
    compare.write_report(runs, tmp_path / "report")
    assert "| Pendulum | ppo_playground |" in (tmp_path / "report" / "report.md").read_text()


def test_param_diagnostics_against_numpy_on_dict_observations():
    """Random dict observations through Brax's running statistics, random value parameters. The
    largest |mean| is in one entry of the dict and the largest std in the other, so a version
    that read only the first or only the last leaf would fail."""
    from brax.training.acme import running_statistics

    rng = np.random.default_rng()
    obs = {"state": rng.normal(-7.0, 0.5, (64, 5)), "privileged_state": rng.normal(3.0, 2.0, (64, 2))}
    state = running_statistics.init_state(jax.tree_util.tree_map(lambda x: x[0], obs))
    state = running_statistics.update(state, jax.tree_util.tree_map(jnp.asarray, obs))
    value = {"hidden_0": {"kernel": rng.normal(size=(7, 4)), "bias": rng.normal(size=4)}}
    got = ppo.param_diagnostics((state, None, value))
    flat = np.concatenate([obs["state"], obs["privileged_state"]], axis=1)
    np.testing.assert_allclose(got["obs_mean_absmax"], np.abs(flat.mean(0)).max(), rtol=1e-5)
    np.testing.assert_allclose(got["obs_std_max"], flat.std(0).max(), rtol=1e-4)
    norm = np.sqrt(sum((v ** 2).sum() for v in value["hidden_0"].values()))
    np.testing.assert_allclose(got["value_param_norm"], norm, rtol=1e-6)


def test_nan_stops_the_run_with_one_sentence(tmp_path):
    config = pendulum_config(net=16, num_timesteps=1024, num_evals=2, **TINY)
    with pytest.raises(SystemExit, match="Training diverged: the eval return became NaN"):
        ppo.run(config, tmp_path, env=Pendulum(nan_reward=True))
    assert len(read_rows(tmp_path / "metrics.csv")) == 1  # the row that showed it is kept


def test_learns_pendulum_far_better_than_random(tmp_path):
    random_return = random_policy_return(Pendulum())
    assert random_return < -1000
    config = pendulum_config(num_timesteps=1_400_000, num_evals=3)
    summary = ppo.run(config, tmp_path, env=Pendulum())
    rows = read_rows(tmp_path / "metrics.csv")
    first, final = float(rows[0]["eval_return"]), summary["final_eval_mean"]
    # a clear margin: better than random by over half of the gap to the best possible (0)
    assert final > 0.5 * random_return, (final, random_return, first)
    assert final > first + 500


@pytest.mark.slow
def test_dm_control_cartpole_end_to_end(tmp_path):
    """CartpoleBalance, impl jax, through Playground's env, wrapper and tuned config (sizes shrunk):
    one training step, one evaluation, the shared run-directory format."""
    overrides = ["env=CartpoleBalance", "env.impl=jax", "ppo.num_timesteps=80", "ppo.num_evals=1",
                 "ppo.num_envs=8", "ppo.batch_size=8", "ppo.num_minibatches=2",
                 "ppo.unroll_length=5", "ppo.num_updates_per_batch=1",
                 "ppo.num_resets_per_eval=0", "ppo.num_eval_envs=4", "ppo.episode_length=100",
                 "ppo.network_factory.policy_hidden_layer_sizes=[16]",
                 "ppo.network_factory.value_hidden_layer_sizes=[16]"]
    run_dir = tmp_path / "run"
    summary = ppo.run(compose(overrides), run_dir)
    assert {p.name for p in run_dir.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                                   "learning_curve.png", "params_seed0.safetensors"}
    rows = read_rows(run_dir / "metrics.csv")
    assert list(rows[0]) == ppo.METRIC_FIELDS and len(rows) == 1
    assert int(rows[0]["env_steps"]) == 80 == summary["env_steps"]
    assert np.isfinite(float(rows[0]["eval_return"])) and np.isfinite(float(rows[0]["total_loss"]))
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert saved["ppo"]["discounting"] == 0.995 and saved["ppo"]["reward_scaling"] == 10.0
    assert saved["ppo_source"].endswith("dm_control_suite_params.brax_ppo_config('CartpoleBalance')")
    (run,) = compare.load_runs([run_dir])
    assert (run["algorithm"], run["task"], run["domain"]) == ("ppo_playground", "CartpoleBalance",
                                                             "dm_control")
    assert json.loads((run_dir / "summary.json").read_text())["backend"] == "cpu"


def test_command_line_unknown_env_is_one_sentence(tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "purejaxql" / "ppo_playground.py"), "env.name=NoSuchTask",
         f"run_dir={tmp_path}/run"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("Unknown env 'NoSuchTask'; valid names are:") and last.endswith(".")
