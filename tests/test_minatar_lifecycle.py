"""Run lifecycle of purejaxql/pqn_minatar.py: checkpoints and resume (a crashed Breakout-MinAtar
run continued from its last checkpoint equals the uninterrupted run), the refusals, evaluation of
a run directory, the learning-curve plot and the summary that purejaxql/compare.py groups."""

import csv
import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import ROOT, FakeWandb, compose

from purejaxql import compare
from purejaxql import pqn_minatar as pqn

# 2 seeds, 6 chunks of 2 updates of 8 envs x 4 steps, a checkpoint every 2 chunks
TINY = ["alg.num_envs=8", "alg.num_steps=4", "alg.num_minibatches=2", "alg.num_epochs=1",
        "alg.conv_filters=4", "alg.hidden=16", "alg.num_eval_envs=4", "alg.total_timesteps=384",
        "num_evals=6", "num_seeds=2", "seed=5", "checkpoint_every=2"]


def config_of(*overrides):
    config = compose(config_name="pqn_minatar", overrides=TINY + list(overrides))
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


pytestmark = pytest.mark.usefixtures("compilation_cache")  # conftest.py


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """The uninterrupted run."""
    run_dir = tmp_path_factory.mktemp("full")
    pqn.run(config_of(), run_dir)
    return run_dir


class Crash(Exception):
    pass


def metrics_without_wall_time(run_dir):
    with open(run_dir / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


def tensors(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


def test_resumed_run_continues_the_metrics_and_equals_the_uninterrupted_run(
        full_run, tmp_path, monkeypatch):
    wandb = FakeWandb()  # the crashed and the resumed run log to one wandb run
    monkeypatch.setitem(sys.modules, "wandb", wandb)
    config = config_of("wandb.mode=offline")
    log = pqn.RunLogger.__call__

    def crash_after_third_chunk(self, chunk, metrics):
        log(self, chunk, metrics)  # the rows of chunk 3 reach metrics.csv, no checkpoint follows
        if int(chunk) == 2:
            raise Crash

    with monkeypatch.context() as m:
        m.setattr(pqn.RunLogger, "__call__", crash_after_third_chunk)
        with pytest.raises(Crash):
            pqn.run(config, tmp_path)
    from safetensors import safe_open

    with safe_open(str(tmp_path / pqn.CHECKPOINT), "numpy") as f:
        meta = {k: json.loads(v) for k, v in f.metadata().items()}
    assert meta["chunks_done"] == 2 and meta["update"] == 4 and meta["wall_time"] > 0
    assert tensors(tmp_path / pqn.CHECKPOINT)[".update"].tolist() == [4, 4]
    assert len(metrics_without_wall_time(tmp_path)) == 3 * 2  # 3 chunks x 2 seeds logged
    assert not (tmp_path / "summary.json").exists()
    assert not list(tmp_path.glob("*.tmp"))  # written atomically, nothing left half-done

    # a fresh run may not overwrite it; resuming with another training setting is refused
    with pytest.raises(pqn.ConfigError, match="already holds a run's checkpoint; pass resume=true"):
        pqn.run(config, tmp_path)
    other = config_of("resume=true", "alg.lr=0.002")
    with pytest.raises(pqn.ConfigError, match=r"Cannot resume .*: alg.lr is 0.0005 in the "
                                              r"run's config.yaml but 0.002 now, so resume it with"):
        pqn.run(other, tmp_path)

    resumed = config_of("resume=true", "checkpoint_every=1", "eval.episodes=7",  # free to differ
                        "wandb.mode=offline")
    summary = pqn.run(resumed, tmp_path)
    first, second = wandb.inits
    assert first["id"] == second["id"] == (tmp_path / "wandb_id.txt").read_text()
    assert first["resume"] == second["resume"] == "allow"
    assert wandb.steps == [64, 128, 192, 192, 256, 320, 384]  # chunk 3 redone after the resume
    rows = metrics_without_wall_time(tmp_path)
    assert rows == metrics_without_wall_time(full_run)  # chunk 3 dropped and redone, none missing
    assert [(int(r["seed"]), int(r["update"])) for r in rows] == \
        [(s, u) for u in range(2, 13, 2) for s in (5, 6)]
    wall = [float(r["wall_time"]) for r in pqn.read_metrics(tmp_path / "metrics.csv")]
    assert wall == sorted(wall)  # the clock goes on from the checkpoint's
    assert summary["resumed_at_chunk"] == 2 and summary["env_steps"] == 384
    assert summary["final_eval_return"] == json.loads(
        (full_run / "summary.json").read_text())["final_eval_return"]

    # the whole final state (parameters, optimiser, env states and observations, RNG) is identical
    a, b = tensors(full_run / pqn.CHECKPOINT), tensors(tmp_path / pqn.CHECKPOINT)
    assert a.keys() == b.keys()
    for part in (".rng", ".opt_state", ".env_state.obs", ".env_state.inner.ball_x"):
        assert any(k.startswith(part) for k in a), part
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert b[".update"].tolist() == [12, 12]
    for seed in (5, 6):
        p, q = (tensors(d / f"params_seed{seed}.safetensors") for d in (full_run, tmp_path))
        assert p.keys() == q.keys() and all(np.array_equal(p[k], q[k]) for k in p)


def test_resume_without_checkpoint_says_so(tmp_path):
    with pytest.raises(pqn.ConfigError, match="holds no checkpoint.safetensors .* without "
                                              "resume=true") as err:
        pqn.run(config_of("resume=true"), tmp_path)
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_checkpoint_restores_the_train_state_and_rejects_another_config(full_run):
    template = jax.eval_shape(pqn.make_trainer(config_of()).init, 5)
    ts, meta = pqn.load_checkpoint(full_run, template)
    assert meta["chunks_done"] == 6 and meta["update"] == 12
    assert jax.tree.structure(ts) == jax.tree.structure(template)
    assert ts.env_state.obs.shape == (2, 8, 10, 10, 4)  # seeds, envs, Breakout's observation
    small = pqn.make_trainer(config_of("alg.hidden=8")).init
    with pytest.raises(pqn.ConfigError, match="does not fit this config"):
        pqn.load_checkpoint(full_run, jax.eval_shape(small, 5))


def test_eval_mode_reports_each_seed(full_run):
    result = pqn.evaluate_run(full_run, 6)
    saved = json.loads((full_run / "eval.json").read_text())
    assert saved == result and saved["episodes"] == 6 and saved["env"] == "Breakout-MinAtar"
    assert [s["seed"] for s in saved["seeds"]] == [5, 6]
    for s in saved["seeds"]:
        assert len(s["returns"]) == 6 and np.isfinite(s["returns"]).all()
        assert min(s["returns"]) >= 0  # Breakout scores
        assert s["mean"] == pytest.approx(np.mean(s["returns"]))
        assert s["std"] == pytest.approx(np.std(s["returns"]))
    assert saved["mean"] == pytest.approx(np.mean([s["mean"] for s in saved["seeds"]]))
    with pytest.raises(pqn.ConfigError, match="eval.episodes must be a positive integer"):
        pqn.evaluate_run(full_run, 0)


def test_modes_need_a_run_directory(tmp_path):
    with pytest.raises(pqn.ConfigError, match="not a run directory of this script"):
        pqn.evaluate_run(tmp_path, 4)
    (tmp_path / "config.yaml").write_text("env: Breakout-MinAtar\n")
    with pytest.raises(pqn.ConfigError, match="holds no params_seed<N>.safetensors yet"):
        pqn.evaluate_run(tmp_path, 4)
    with pytest.raises(pqn.ConfigError, match="holds no metrics.csv"):
        pqn.plot_run(tmp_path)


def test_learning_curve_png_and_plot_mode(full_run):
    path = full_run / "learning_curve.png"  # written at the end of training
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    path.unlink()
    out = subprocess.run([sys.executable, str(ROOT / "purejaxql" / "pqn_minatar.py"), "mode=plot",
                          f"run_dir={full_run}"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (full_run / ".hydra" / "plot" / "overrides.yaml").exists()  # not over a training's record


def test_summary_names_the_algorithm_for_compare(full_run):
    saved = json.loads((full_run / "summary.json").read_text())
    assert saved["algorithm"] == "pqn_minatar" and saved["seeds"] == [5, 6]
    [found] = compare.load_runs([full_run])  # a run_dir outside runs/<algorithm>/ ...
    assert (found["algorithm"], found["task"], found["domain"]) == (
        "pqn_minatar", "Breakout-MinAtar", "minatar")  # ... still groups as PQN


def test_resume_run_dir_shorthand_trains_with_the_runs_own_config(tmp_path):
    """`resume=<run dir>` needs no repeat of the original command: the settings come from
    config.yaml, resume-free ones from the command line, any other given must agree."""
    import yaml

    assert pqn.expand_resume(["resume=runs/x"]) == ["run_dir=runs/x", "resume=true"]
    assert pqn.expand_resume(["resume=true"]) == ["resume=true"]
    saved = compose("pqn_minatar", TINY)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    given = [f"run_dir={tmp_path}", "resume=true", "checkpoint_every=3", "wandb.mode=offline",
             "seed=5"]
    config = pqn.resumed_config(tmp_path, compose("pqn_minatar", given), given)
    assert config["checkpoint_every"] == 3 and config["wandb"]["mode"] == "offline"
    assert config["resume"] is True and config["run_dir"] == str(tmp_path)
    assert pqn.config_difference(saved, config) is None
    bad = given + ["alg.lr=0.002"]
    with pytest.raises(pqn.ConfigError, match=r"alg.lr is 0.0005 in the run's config.yaml but 0.002 now; a resumed run trains"):
        pqn.resumed_config(tmp_path, compose("pqn_minatar", bad), bad)
    with pytest.raises(pqn.ConfigError, match="holds no config.yaml"):
        pqn.resumed_config(tmp_path / "nothing", compose("pqn_minatar", given), given)
    proc = subprocess.run([sys.executable, str(ROOT / "purejaxql" / "pqn_minatar.py"),
                           f"resume={tmp_path / 'nothing'}"], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode != 0 and "it holds no config.yaml" in proc.stderr, proc.stderr[-2000:]
