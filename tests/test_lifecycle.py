"""Run lifecycle of purejaxql/pqn_playground.py: checkpoints and resume (a crashed run continued
from its last checkpoint equals the uninterrupted run), evaluation of a run directory, video,
ONNX export of the actor and the learning-curve plot."""

import csv
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import ROOT, SMALL, FakeWandb, compose
from envs import CounterEnv, GymnaxPendulum

from purejaxql import pqn_playground as pqn

# 2 seeds, 6 chunks of 2 updates, a checkpoint every 2 chunks
PENDULUM = SMALL + ["alg.total_timesteps=1536", "num_evals=6", "num_seeds=2", "seed=5",
                    "checkpoint_every=2", "alg.num_eval_envs=4"]
ENV = dict(env=GymnaxPendulum(), episode_length=GymnaxPendulum.episode_length)


pytestmark = pytest.mark.usefixtures("compilation_cache")  # conftest.py


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """The uninterrupted run."""
    run_dir = tmp_path_factory.mktemp("full")
    pqn.run(compose(overrides=PENDULUM), run_dir, **ENV)
    return run_dir


class Crash(Exception):
    pass


def crash_after_third_chunk(config, run_dir, monkeypatch):
    """Run `config` until chunk 3 is logged (its rows reach metrics.csv) and crash before the
    checkpoint that would follow: the last checkpoint is the one after chunk 2."""
    log = pqn.RunLogger.__call__

    def log_then_crash(self, chunk, metrics):
        log(self, chunk, metrics)
        if int(chunk) == 2:
            raise Crash

    with monkeypatch.context() as m:
        m.setattr(pqn.RunLogger, "__call__", log_then_crash)
        with pytest.raises(Crash):
            pqn.run(config, run_dir, **ENV)


def metrics_without_wall_time(run_dir):
    with open(run_dir / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


def tensors(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


def test_resumed_run_continues_the_metrics_and_equals_the_uninterrupted_run(
        full_run, tmp_path, monkeypatch):
    config = compose(overrides=PENDULUM)
    crash_after_third_chunk(config, tmp_path, monkeypatch)
    from safetensors import safe_open

    with safe_open(str(tmp_path / pqn.CHECKPOINT), "numpy") as f:
        meta = {k: json.loads(v) for k, v in f.metadata().items()}
    assert meta["chunks_done"] == 2 and meta["update"] == 4
    assert len(metrics_without_wall_time(tmp_path)) == 3 * 2  # 3 chunks x 2 seeds logged
    assert not (tmp_path / "summary.json").exists()

    # a fresh run may not overwrite it; resuming with another training setting is refused
    with pytest.raises(pqn.ConfigError, match="already holds a run's checkpoint; pass resume=true"):
        pqn.run(config, tmp_path, **ENV)
    other = compose(overrides=PENDULUM + ["resume=true", "alg.lr_start=0.002"])
    with pytest.raises(pqn.ConfigError, match=r"Cannot resume .*: alg.lr_start is 0.0001 in the "
                                              r"run's config.yaml but 0.002 now, so resume it with"):
        pqn.run(other, tmp_path, **ENV)

    resumed = compose(overrides=PENDULUM + ["resume=true", "checkpoint_every=1"])
    summary = pqn.run(resumed, tmp_path, **ENV)
    rows = metrics_without_wall_time(tmp_path)
    assert rows == metrics_without_wall_time(full_run)  # chunk 3 dropped and redone, none missing
    assert [(int(r["seed"]), int(r["update"])) for r in rows] == \
        [(s, u) for u in range(2, 13, 2) for s in (5, 6)]
    wall = [float(r["wall_time"]) for r in pqn.read_metrics(tmp_path / "metrics.csv")]
    assert wall == sorted(wall)  # the clock goes on from the checkpoint's
    assert summary["resumed_at_chunk"] == 2 and summary["env_steps"] == 1536
    assert summary["final_eval_return"] == json.loads(
        (full_run / "summary.json").read_text())["final_eval_return"]

    # the whole final state (parameters, optimisers, normalisers, env states, RNG) is identical
    a, b = tensors(full_run / pqn.CHECKPOINT), tensors(tmp_path / pqn.CHECKPOINT)
    assert a.keys() == b.keys() and any(".rng" in k for k in a) and any(".actor_opt" in k for k in a)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert b[".update"].tolist() == [12, 12]
    for seed in (5, 6):
        p, q = (tensors(d / f"params_seed{seed}.safetensors") for d in (full_run, tmp_path))
        assert p.keys() == q.keys() and all(np.array_equal(p[k], q[k]) for k in p)


def test_resume_from_a_checkpoint_without_env_states(full_run, tmp_path, monkeypatch):
    light = PENDULUM + ["checkpoint_envs=false"]
    crash_after_third_chunk(compose(overrides=light), tmp_path, monkeypatch)
    saved = tensors(tmp_path / pqn.CHECKPOINT)
    assert any(".actor_opt" in k for k in saved) and ".rng" in saved
    assert not any(k.startswith(pqn.ENV_LEAVES) for k in saved)
    assert len(saved) < len(tensors(full_run / pqn.CHECKPOINT))
    loaded, load = [], pqn.load_checkpoint  # what run's resume loads, fresh env states included

    def spy(*args):
        ts, meta = load(*args)
        loaded.append((jax.device_get(ts), meta))  # a copy: run's first chunk donates ts
        return ts, meta

    monkeypatch.setattr(pqn, "load_checkpoint", spy)
    summary = pqn.run(compose(overrides=light + ["resume=true"]), tmp_path, **ENV)
    # the fresh env states got reset keys of their own, not those of the run's first chunks
    (ts, meta), = loaded
    first = jax.jit(pqn.make_trainer(compose(overrides=light), **ENV).init)(5)
    assert meta["chunks_done"] == 2 and ts.env_state.rng.shape == first.env_state.rng.shape
    assert not np.any(np.all(np.asarray(ts.env_state.rng) == np.asarray(first.env_state.rng), -1))
    np.testing.assert_array_equal(ts.env_state.steps, first.env_state.steps)
    np.testing.assert_array_equal(ts.update, [4, 4])  # the rest comes from the checkpoint
    rows, full = metrics_without_wall_time(tmp_path), metrics_without_wall_time(full_run)
    assert [(int(r["seed"]), int(r["update"])) for r in rows] == \
        [(s, u) for u in range(2, 13, 2) for s in (5, 6)]
    assert rows[:4] == full[:4]  # the two chunks before the checkpoint: the same run
    assert rows[4:] != full[4:]  # then the envs started new episodes
    assert all(np.isfinite(float(r["eval_return"])) for r in rows)
    assert summary["resumed_at_chunk"] == 2 and summary["env_steps"] == 1536
    assert tensors(tmp_path / pqn.CHECKPOINT)[".update"].tolist() == [12, 12]


def test_resumed_run_logs_on_to_the_same_wandb_run(tmp_path, monkeypatch):
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    config = compose(overrides=PENDULUM + ["wandb.mode=offline"])
    crash_after_third_chunk(config, tmp_path, monkeypatch)
    pqn.run(compose(overrides=PENDULUM + ["wandb.mode=offline", "resume=true"]), tmp_path, **ENV)
    first, second = fake.inits
    assert first["id"] == second["id"] == (tmp_path / "wandb_id.txt").read_text()
    assert first["resume"] == second["resume"] == "allow" and len(first["id"]) == 12
    assert fake.steps == [256, 512, 768, 768, 1024, 1280, 1536]  # chunk 3 is redone after resume
    # a fresh run in a directory left with an old id (no checkpoint) starts a wandb run of its own
    (tmp_path / "fresh").mkdir()
    (tmp_path / "fresh" / "wandb_id.txt").write_text("oldrun")
    pqn.run(config, tmp_path / "fresh", **ENV)
    assert fake.inits[-1]["id"] not in ("oldrun", first["id"])


def test_resume_without_checkpoint_says_so(tmp_path):
    config = compose(overrides=PENDULUM + ["resume=true"])
    with pytest.raises(pqn.ConfigError, match="holds no checkpoint.safetensors .* without resume=true"):
        pqn.run(config, tmp_path, **ENV)


def test_resume_run_dir_shorthand_trains_with_the_runs_own_config(tmp_path):
    """`resume=<run dir>` (the issue's form) needs no repeat of the original command: the
    settings come from config.yaml, resume-free ones from the command line, and any other
    setting given must agree with config.yaml."""
    assert pqn.expand_resume(["resume=runs/x", "wandb.mode=offline"]) == [
        "run_dir=runs/x", "resume=true", "wandb.mode=offline"]
    assert pqn.expand_resume(["resume=true", "seed=1"]) == ["resume=true", "seed=1"]
    import yaml

    saved = compose(overrides=PENDULUM)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    given = [f"run_dir={tmp_path}", "resume=true", "checkpoint_every=3", "num_seeds=2",
             "env.menagerie_path=/m"]
    composed = compose(overrides=given)  # the default task, small config not repeated
    config = pqn.resumed_config(tmp_path, composed, given)
    assert config["checkpoint_every"] == 3 and config["env"]["menagerie_path"] == "/m"
    assert config["resume"] is True and config["run_dir"] == str(tmp_path)
    assert pqn.config_difference(saved, config) is None  # trains exactly the saved config
    assert config["alg"]["num_envs"] == 16 and config["seed"] == 5
    bad = given + ["alg.lr_start=0.002"]
    with pytest.raises(pqn.ConfigError, match=r"alg.lr_start is 0.0001 in the run's config.yaml "
                                              r"but 0.002 now; a resumed run trains with"):
        pqn.resumed_config(tmp_path, compose(overrides=bad), bad)
    with pytest.raises(pqn.ConfigError, match="holds no config.yaml"):
        pqn.resumed_config(tmp_path / "nothing", composed, given)
    proc = subprocess.run([sys.executable, str(ROOT / "purejaxql" / "pqn_playground.py"),
                           f"resume={tmp_path / 'nothing'}"], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode != 0 and "it holds no config.yaml" in proc.stderr, proc.stderr[-2000:]


def test_checkpoint_restores_the_train_state(full_run):
    trainer = pqn.make_trainer(compose(overrides=PENDULUM), **ENV)
    template = jax.eval_shape(trainer.init, 5)
    ts, meta = pqn.load_checkpoint(full_run, template)
    assert meta["chunks_done"] == 6 and meta["update"] == 12
    assert jax.tree.structure(ts) == jax.tree.structure(template)
    assert ts.obs_stats["actor"].mean.shape == (2, 3)  # 2 seeds, Pendulum's 3 observations
    small = compose(overrides=PENDULUM + ["alg.actor_hidden=[16,16]"])
    template = jax.eval_shape(pqn.make_trainer(small, **ENV).init, 5)
    with pytest.raises(pqn.ConfigError, match="does not fit this config"):
        pqn.load_checkpoint(full_run, template)


def test_eval_mode_reports_each_seed(full_run):
    result = pqn.evaluate_run(full_run, 6, **ENV)
    saved = json.loads((full_run / "eval.json").read_text())
    assert saved == result and saved["episodes"] == 6
    assert [s["seed"] for s in saved["seeds"]] == [5, 6]
    for s in saved["seeds"]:
        assert len(s["returns"]) == 6 and np.isfinite(s["returns"]).all()
        assert s["mean"] == pytest.approx(np.mean(s["returns"]))
        assert -2000 < s["mean"] < 0  # Pendulum returns
    assert saved["mean"] == pytest.approx(np.mean([s["mean"] for s in saved["seeds"]]))
    with pytest.raises(pqn.ConfigError, match="eval.episodes must be a positive integer"):
        pqn.evaluate_run(full_run, 0, **ENV)


def test_learning_curve_png(full_run, tmp_path):
    path = full_run / "learning_curve.png"  # written at the end of training
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    path.unlink()
    out = subprocess.run([sys.executable, str(ROOT / "purejaxql" / "pqn_playground.py"), "mode=plot",
                          f"run_dir={full_run}"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (full_run / ".hydra" / "plot" / "overrides.yaml").exists()  # not over a training's record
    with pytest.raises(pqn.ConfigError, match="holds no metrics.csv"):
        pqn.plot_run(tmp_path)


def test_onnx_actor_matches_the_jax_actor(full_run):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("jax2onnx")
    paths = pqn.export_onnx(full_run, **ENV)
    assert [p.name for p in paths] == ["actor_seed5.onnx", "actor_seed6.onnx"]
    config, trainer, params = pqn.load_run(full_run, **ENV)
    obs = np.random.default_rng(0).normal(0.0, 3.0, size=(257, 3)).astype(np.float32)
    for path, (seed, actor_params, stats) in zip(paths, params):
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        assert [i.name for i in session.get_inputs()] == ["obs"]
        got = session.run(["action"], {"obs": obs})[0]
        with jax.default_matmul_precision("highest"):
            want = np.asarray(trainer.policy(actor_params, stats, {"actor": obs}))
        assert got.shape == (257, 1)
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
        assert np.abs(want).max() > 1e-3  # a real policy, not zeros


def test_missing_onnx_exporter_says_what_to_install(full_run, monkeypatch):
    monkeypatch.setitem(sys.modules, "jax2onnx", None)  # import fails as if not installed
    with pytest.raises(pqn.ConfigError, match=r"pip install 'purejaxql\[export\]'"):
        pqn.export_onnx(full_run, **ENV)


def gl_backend():
    """A MUJOCO_GL value that renders here (egl, then osmesa), or None."""
    probe = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom "
             "size=\"1\"/></worldbody></mujoco>'); mujoco.Renderer(m, 8, 8).render()")
    for backend in ("egl", "osmesa"):
        env = dict(os.environ, MUJOCO_GL=backend)
        if subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                          timeout=120).returncode == 0:
            return backend
    return None


@pytest.mark.slow
def test_video_of_a_dm_control_run(tmp_path):
    backend = gl_backend()
    if backend is None:
        pytest.skip("no OpenGL backend renders here (tried MUJOCO_GL=egl and osmesa; "
                    "apt-get install libegl1 libgl1-mesa-dri, or libosmesa6)")
    import yaml

    mediapy = pqn.use_ffmpeg()
    # a run directory with an untrained policy: config.yaml and params as training writes them
    config = compose(overrides=SMALL + ["env=CartpoleBalance", "env.impl=jax", "alg.num_envs=4",
                                        "alg.total_timesteps=1024"])
    ts = jax.jit(pqn.make_trainer(config).init)(0)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
    pqn.save_params(ts, config, tmp_path)
    env = dict(os.environ, MUJOCO_GL=backend)
    out = subprocess.run([sys.executable, "-m", "purejaxql.pqn_playground", "mode=video",
                          f"run_dir={tmp_path}", "video.frames=6", "video.width=96",
                          "video.height=64"], env=env, capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    video = mediapy.read_video(str(tmp_path / "video_seed0.mp4"))
    assert video.shape == (6, 64, 96, 3) and video.std() > 1  # 6 frames of a real picture


class DrawnCounter(CounterEnv):
    """CounterEnv ending at t = 4, with a renderer that records the states it is given."""
    dt = 0.05

    def __init__(self):
        super().__init__(terminate_at=4)
        self.drawn = []

    def render(self, trajectory, height, width, camera=None):
        self.drawn.append([float(s.data["t"]) for s in trajectory])
        return [np.full((height, width, 3), 50 * i, np.uint8) for i in range(len(trajectory))]


def test_video_of_an_episode_that_terminates_ends_on_its_terminal_frame(tmp_path):
    env = DrawnCounter()
    config = compose(overrides=SMALL + ["alg.total_timesteps=256", "num_evals=1"])
    pqn.run(config, tmp_path, env=env, episode_length=20)
    pqn.record_video(tmp_path, frames=10, width=16, height=16, env=env, episode_length=20)
    assert env.drawn == [[0.0, 1.0, 2.0, 3.0, 4.0]]  # reset, steps 1-4 (4 terminates), not step 5
    assert (tmp_path / "video_seed0.mp4").stat().st_size > 0
