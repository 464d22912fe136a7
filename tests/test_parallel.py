"""Data- and seed-parallel training over several devices (parallel.mode), on 4 virtual CPU
devices: parameters stay identical across devices, and a 4-device run matches a 1-device run of
the same global batch.

The default suite checks data parallelism of each script against one device. The further checks
(several minibatches, seeds mode, domain randomisation) are marked `multidevice` and deselected
by default to keep CI short (on their own they took 6 min 25 s on 2 CPU cores on 2026-12-21):
`pytest -m multidevice` runs them."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, compose

WORKER = ROOT / "tests" / "parallel_worker.py"
MINATAR_TINY = ["alg.num_envs=8", "alg.num_steps=4", "alg.num_epochs=2", "alg.conv_filters=4",
                "alg.hidden=16", "alg.num_eval_envs=8", "alg.total_timesteps=256", "num_evals=2"]


def minatar_config(*overrides):
    config = compose(config_name="pqn_minatar", overrides=MINATAR_TINY + list(overrides))
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


def run_on_devices(script, runs, tmp_path, devices=4, randomised=False):
    spec, out = tmp_path / "spec.json", tmp_path / "out.npz"
    spec.write_text(json.dumps({"script": script, "runs": runs, "randomised": randomised}))
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(WORKER), str(spec), str(out)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = np.load(out)
    assert int(data["device_count"]) == devices
    return data


def params(data, name):
    return [data[k] for k in sorted((k for k in data if k.startswith(f"{name}/param/")),
                                    key=lambda k: int(k.rsplit("/", 1)[1]))]


# One minibatch per epoch: the minibatch is then the whole global batch on any number of devices,
# so 4-device and 1-device runs see the same data and must agree up to float reassociation.
MINATAR_DATA4 = ("alg.num_minibatches=1", "parallel.num_devices=4")


@pytest.fixture(scope="module")
def minatar_runs(tmp_path_factory):
    runs = {"data4": minatar_config(*MINATAR_DATA4),
            "data1": minatar_config("alg.num_minibatches=1", "parallel.num_devices=1")}
    return run_on_devices("pqn_minatar", runs, tmp_path_factory.mktemp("minatar"))


@pytest.fixture(scope="module")
def minatar_more_runs(tmp_path_factory):
    # Several minibatches on 4 devices (against data4 of minatar_runs, trained again here);
    # seeds mode: 4 seeds, one per device, against the same 4 seeds on one.
    runs = {
        "data4": minatar_config(*MINATAR_DATA4),
        "data4_mb": minatar_config("alg.num_minibatches=2", "parallel.num_devices=4"),
        "seeds4": minatar_config("alg.num_minibatches=2", "parallel.mode=seeds", "num_seeds=4",
                                 "parallel.num_devices=4"),
        "seeds1": minatar_config("alg.num_minibatches=2", "parallel.mode=seeds", "num_seeds=4",
                                 "parallel.num_devices=1"),
    }
    return run_on_devices("pqn_minatar", runs, tmp_path_factory.mktemp("minatar_more"))


def test_minatar_data_parallel_keeps_identical_parameters_on_every_device(minatar_runs):
    assert int(minatar_runs["data4/num_shards"]) == 4
    assert int(minatar_runs["data4/replicas_equal"]) == 1


def test_minatar_data_parallel_matches_one_device(minatar_runs):
    for a, b in zip(params(minatar_runs, "data4"), params(minatar_runs, "data1")):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    for key in ("td_loss", "q_mean", "target_mean", "eval_return", "train_episodes"):
        np.testing.assert_allclose(minatar_runs[f"data4/metric/{key}"],
                                   minatar_runs[f"data1/metric/{key}"], rtol=1e-4, atol=1e-5,
                                   err_msg=key)


@pytest.mark.multidevice
def test_minatar_data_parallel_with_several_minibatches_runs_finite(minatar_more_runs):
    runs = minatar_more_runs
    assert int(runs["data4_mb/num_shards"]) == 4
    assert int(runs["data4_mb/replicas_equal"]) == 1
    for key in ("td_loss", "q_mean", "eval_return"):
        assert np.isfinite(runs[f"data4_mb/metric/{key}"]).all()
    # its minibatches are drawn per device, so its parameters differ from data4's
    assert not np.allclose(params(runs, "data4_mb")[0], params(runs, "data4")[0])


@pytest.mark.multidevice
def test_minatar_seeds_over_devices_match_one_device(minatar_more_runs):
    runs = minatar_more_runs
    assert int(runs["seeds4/num_shards"]) == 4
    assert runs["seeds4/metric/td_loss"].shape == (2, 4)
    for a, b in zip(params(runs, "seeds4"), params(runs, "seeds1")):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    for key in ("td_loss", "eval_return"):
        np.testing.assert_allclose(runs[f"seeds4/metric/{key}"], runs[f"seeds1/metric/{key}"],
                                   rtol=1e-5, atol=1e-6)


def test_minatar_parallel_sizes_are_checked_before_compiling():
    from purejaxql import pqn_minatar as pqn

    with pytest.raises(pqn.ConfigError, match="parallel.num_devices = 3 but 1 device"):
        pqn.make_train(minatar_config("parallel.num_devices=3"))
    with pytest.raises(pqn.ConfigError, match="parallel.mode must be"):
        pqn.make_train(minatar_config("parallel.mode=hosts"))


# ---------------------------------------------------------------------------------------------
# pqn_playground (the cheap Pendulum behind Playground's env interface, tests/envs.py)
# ---------------------------------------------------------------------------------------------

PLAYGROUND_TINY = ["alg.num_envs=16", "alg.num_steps=8", "alg.num_epochs=2",
                   "alg.actor_hidden=[32,32]", "alg.critic_hidden=[64,64]", "alg.num_eval_envs=8",
                   "alg.total_timesteps=512", "num_evals=2", "alg.normalize_reward=true"]


def playground_config(*overrides):
    config = compose(overrides=PLAYGROUND_TINY + list(overrides))
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


@pytest.fixture(scope="module")
def playground_runs(tmp_path_factory):
    runs = {"data4": playground_config("alg.num_minibatches=1", "parallel.num_devices=4"),
            "data1": playground_config("alg.num_minibatches=1", "parallel.num_devices=1")}
    return run_on_devices("pqn_playground", runs, tmp_path_factory.mktemp("playground"))


@pytest.fixture(scope="module")
def playground_more_runs(tmp_path_factory):
    runs = {
        "data4_mb": playground_config("alg.num_minibatches=4", "parallel.num_devices=4",
                                      "alg.bootstrap=executed"),
        "seeds4": playground_config("alg.num_minibatches=4", "parallel.mode=seeds",
                                    "num_seeds=4", "parallel.num_devices=4"),
        "seeds1": playground_config("alg.num_minibatches=4", "parallel.mode=seeds",
                                    "num_seeds=4", "parallel.num_devices=1"),
    }
    return run_on_devices("pqn_playground", runs, tmp_path_factory.mktemp("playground_more"))


def test_playground_data_parallel_keeps_identical_parameters_on_every_device(playground_runs):
    assert int(playground_runs["data4/num_shards"]) == 4
    assert int(playground_runs["data4/replicas_equal"]) == 1


def test_playground_data_parallel_matches_one_device(playground_runs):
    # actor and critic parameters, with normaliser statistics (obs and reward) combined over
    # the devices: any per-device statistic would make them drift apart
    for a, b in zip(params(playground_runs, "data4"), params(playground_runs, "data1")):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    for key in ("critic_loss", "actor_loss", "q_mean", "target_mean", "eval_return",
                "train_episodes"):
        np.testing.assert_allclose(playground_runs[f"data4/metric/{key}"],
                                   playground_runs[f"data1/metric/{key}"], rtol=1e-4, atol=1e-4,
                                   err_msg=key)


@pytest.mark.multidevice
def test_playground_data_parallel_with_several_minibatches_runs_finite(playground_more_runs):
    runs = playground_more_runs
    assert int(runs["data4_mb/num_shards"]) == 4
    assert int(runs["data4_mb/replicas_equal"]) == 1
    for key in ("critic_loss", "actor_loss", "eval_return"):
        assert np.isfinite(runs[f"data4_mb/metric/{key}"]).all()


@pytest.mark.multidevice
def test_playground_seeds_over_devices_match_one_device(playground_more_runs):
    runs = playground_more_runs
    assert int(runs["seeds4/num_shards"]) == 4
    for a, b in zip(params(runs, "seeds4"), params(runs, "seeds1")):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(runs["seeds4/metric/eval_return"],
                               runs["seeds1/metric/eval_return"], rtol=1e-5, atol=1e-3)


@pytest.mark.multidevice
def test_playground_data_parallel_domain_randomisation_matches_one_device(tmp_path):
    """A randomised task (CartpoleBalance with a toy pole-mass randomiser) on 4 devices: the
    devices together hold the same per-env models as on one, and one update of training on
    them ends in the same env states, parameters and metrics as on one device."""
    tiny = ["env=CartpoleBalance", "env.impl=jax", "alg.num_envs=8", "alg.num_steps=2",
            "alg.num_minibatches=1", "alg.num_eval_envs=4", "alg.total_timesteps=16", "num_seeds=2"]
    runs = {"data4": playground_config(*tiny, "parallel.num_devices=4"),
            "data1": playground_config(*tiny, "parallel.num_devices=1")}
    out = run_on_devices("pqn_playground", runs, tmp_path, randomised=True)
    assert out["data4/model_keys"].shape[:2] == (2, 8)
    np.testing.assert_array_equal(out["data4/model_keys"], out["data1/model_keys"])
    np.testing.assert_allclose(out["data4/obs"], out["data1/obs"], rtol=1e-6, atol=1e-6)
    assert not np.array_equal(out["data4/model_keys"][0], out["data4/model_keys"][1])
    assert int(out["data4/num_shards"]) == 4 and int(out["data4/replicas_equal"]) == 1
    assert len(params(out, "data4")) == len(params(out, "data1")) > 0
    for a, b in zip(params(out, "data4"), params(out, "data1")):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    for key in ("critic_loss", "actor_loss", "eval_return"):
        assert np.isfinite(out[f"data4/metric/{key}"]).all(), key
        np.testing.assert_allclose(out[f"data4/metric/{key}"], out[f"data1/metric/{key}"],
                                   rtol=1e-4, atol=1e-4, err_msg=key)


def test_playground_parallel_sizes_are_checked_before_compiling():
    from purejaxql import pqn_playground as pqn

    with pytest.raises(pqn.ConfigError, match="parallel.num_devices = 2 but 1 device"):
        pqn.select_devices(playground_config("parallel.num_devices=2"))
    with pytest.raises(pqn.ConfigError, match="parallel.mode must be"):
        pqn.validate(playground_config("parallel.mode=hosts"))
