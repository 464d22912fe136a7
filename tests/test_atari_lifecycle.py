"""Run lifecycle of purejaxql/pqn_atari.py: checkpoints and resume (a run crashed between
checkpoints continues from its last one: the update counter, optimiser and RNG go on, metrics.csv
has every row once; the envs restart, so the metrics are not those of an uninterrupted run),
the refusals, mode=eval's eval.json and the learning-curve plot. LunarLander keeps it fast."""

import json
import subprocess
import sys
from types import SimpleNamespace

import jax
import numpy as np
import pytest
from conftest import ROOT, FakeWandb, compose

from purejaxql import compare
from purejaxql import pqn_atari as pqn

pytest.importorskip("envpool")

# 2 seeds, 4 chunks of 2 updates of 4 envs x 8 steps, a checkpoint every 2 chunks
LANDER = ["env=LunarLander-v3", "alg.num_envs=4", "alg.num_steps=8", "alg.num_minibatches=2",
          "alg.num_epochs=1", "alg.mlp_hidden=[32,32]", "alg.total_timesteps=256", "num_logs=4",
          "num_seeds=2", "seed=3", "checkpoint_every=2",
          "env_interface=host"]  # the GPU default: run() drives the host loop
SEEDS = (3, 4)


def config(*overrides):
    return compose("pqn_atari", LANDER + list(overrides))


class Crash(Exception):
    pass


def tensors(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


def rows_of(run_dir):
    return pqn.read_metrics(run_dir / "metrics.csv")


def lines_of(run_dir):
    return (run_dir / "metrics.csv").read_text().splitlines()


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """A run that crashed after logging chunk 3 (its last checkpoint after chunk 2), then
    resumed; what each stage left behind."""
    run_dir = tmp_path_factory.mktemp("run")
    wandb = FakeWandb()  # the crashed and the resumed run log to one wandb run
    log = pqn.RunLogger.__call__

    def crash_after_third_chunk(self, chunk, metrics):
        log(self, chunk, metrics)  # the rows of chunk 3 reach metrics.csv, no checkpoint follows
        if int(chunk) == 2:
            raise Crash

    with pytest.MonkeyPatch.context() as m:
        m.setattr(pqn.RunLogger, "__call__", crash_after_third_chunk)
        m.setitem(sys.modules, "wandb", wandb)
        with pytest.raises(Crash):
            pqn.run(config("wandb.mode=offline"), run_dir)
    crashed = dict(rows=rows_of(run_dir), lines=lines_of(run_dir),
                   checkpoint=tensors(run_dir / pqn.CHECKPOINT),
                   params={s: tensors(run_dir / f"params_seed{s}.safetensors") for s in SEEDS},
                   summary=(run_dir / "summary.json").exists())
    from safetensors import safe_open

    with safe_open(str(run_dir / pqn.CHECKPOINT), "numpy") as f:
        crashed["meta"] = {k: json.loads(v) for k, v in f.metadata().items()}

    refusals = {}
    for name, overrides in (("fresh", []), ("other", ["resume=true", "alg.lr=0.001"])):
        with pytest.raises(pqn.ConfigError) as err:
            pqn.run(config(*overrides), run_dir)
        refusals[name] = str(err.value)

    loaded = []
    load = pqn.load_checkpoint

    def spy(*args):
        state, meta = load(*args)
        loaded.append(jax.device_get(state))
        return state, meta

    with pytest.MonkeyPatch.context() as m:
        m.setattr(pqn, "load_checkpoint", spy)
        m.setitem(sys.modules, "wandb", wandb)
        summary = pqn.run(config("resume=true", "checkpoint_every=1", "env_threads=1",
                                 "wandb.mode=offline"), run_dir)
    return SimpleNamespace(dir=run_dir, crashed=crashed, refusals=refusals, loaded=loaded[0],
                           summary=summary, wandb=wandb)


def test_crash_leaves_the_last_checkpoint_and_the_rows_logged_after_it(resumed):
    c = resumed.crashed
    assert c["meta"]["chunks_done"] == 2 and c["meta"]["update"] == 4 and c["meta"]["wall_time"] > 0
    assert [(r["seed"], r["update"]) for r in c["rows"]] == \
        [(s, u) for u in (2, 4, 6) for s in SEEDS]
    assert not c["summary"]
    ckpt = c["checkpoint"]
    assert ckpt[".update"].tolist() == 4 and ckpt[".ts.rng"].shape == (2, 2)
    assert any(".ts.opt_state" in k for k in ckpt)
    for i, seed in enumerate(SEEDS):  # params_seed<N> are written with the checkpoint
        for k, v in c["params"][seed].items():
            np.testing.assert_array_equal(ckpt[".ts.params" + "".join(
                f"['{p}']" for p in k.split("/")[1:])][i], v, err_msg=k)


def test_host_loop_reports_the_time_inside_the_env_step(resumed):
    """summary.json of a host-loop run: the seconds this process spent inside the envs' step
    during training, and their share of this process's training time (a resumed run's
    train_seconds also counts the time before the crash, its checkpoint's wall_time)."""
    s, before = resumed.summary, resumed.crashed["meta"]["wall_time"]
    assert s["env_interface"] == "host" and s["env_step_seconds"] > 0
    assert 0 < s["env_step_share"] < 1
    assert s["env_step_share"] == pytest.approx(s["env_step_seconds"] / (s["train_seconds"] - before))


def test_refusals_in_one_sentence(resumed, tmp_path):
    assert resumed.refusals["fresh"] == (
        f"{resumed.dir} already holds a run's checkpoint; pass resume=true to continue it, or "
        f"choose another run_dir.")
    assert resumed.refusals["other"] == (
        f"Cannot resume {resumed.dir}: alg.lr is 0.00025 in the run's config.yaml but 0.001 now, "
        f"so resume it with the settings it was started with (resume=<run dir> reads them from "
        f"config.yaml).")
    with pytest.raises(pqn.ConfigError, match=r"^Cannot resume .*: it holds no "
                                              r"checkpoint.safetensors .* without resume=true\.$"):
        pqn.run(config("resume=true"), tmp_path)
    # a metrics.csv of other columns (an older version of the script) is refused, not appended to
    import shutil

    old = shutil.copytree(resumed.dir, tmp_path / "old")
    lines = lines_of(old)
    (old / "metrics.csv").write_text("".join(line.rsplit(",", 1)[0] + "\n" for line in lines))
    with pytest.raises(pqn.ConfigError, match=r"^Cannot resume: .*metrics.csv has other columns "
                                              r"than this script writes .*start a new run\.$"):
        pqn.run(config("resume=true"), old)
    assert lines_of(old) == [line.rsplit(",", 1)[0] for line in lines]  # left as it was


def test_resume_restores_the_saved_state_exactly(resumed):
    leaves, _ = jax.tree_util.tree_flatten_with_path(resumed.loaded)
    ckpt = resumed.crashed["checkpoint"]
    assert {jax.tree_util.keystr(p) for p, _ in leaves} == set(ckpt)
    for path, x in leaves:
        name = jax.tree_util.keystr(path)
        assert x.dtype == ckpt[name].dtype, name
        np.testing.assert_array_equal(x, ckpt[name], err_msg=name)


def test_resumed_run_logs_on_to_the_same_wandb_run(resumed):
    first, second = resumed.wandb.inits
    assert first["id"] == second["id"] == (resumed.dir / "wandb_id.txt").read_text()
    assert first["resume"] == second["resume"] == "allow"
    assert resumed.wandb.steps == [64, 128, 192, 192, 256]  # chunk 3 redone after the resume


def test_resumed_run_continues_the_counter_and_the_metrics(resumed):
    rows = rows_of(resumed.dir)
    # chunk 3's rows (logged after the checkpoint) were dropped and redone: none twice or missing
    assert [(r["seed"], r["update"]) for r in rows] == \
        [(s, u) for u in (2, 4, 6, 8) for s in SEEDS]
    # the header and the kept rows untouched, wall_time included
    assert lines_of(resumed.dir)[:5] == resumed.crashed["lines"][:5]
    wall = [r["wall_time"] for r in rows]
    assert wall == sorted(wall)  # the clock goes on from the checkpoint's
    # the update counter went on: the linear lr decay (to 0 over 8 updates x 2 minibatches)
    for r in rows:
        assert r["lr"] == pytest.approx(2.5e-4 * (1 - r["update"] / 8), abs=1e-9)
    assert all(np.isfinite(r["loss"]) for r in rows)
    s = resumed.summary
    assert s["algorithm"] == "pqn_atari" and s["resumed_at_chunk"] == 2 and s["env_steps"] == 256
    assert s == json.loads((resumed.dir / "summary.json").read_text())
    final = tensors(resumed.dir / pqn.CHECKPOINT)
    assert final[".update"].tolist() == 8
    counts = [k for k in final if k.endswith(".count")]
    assert counts and all(final[k].tolist() == [16, 16] for k in counts)  # optimiser steps
    # training proceeded from the checkpoint: the parameters moved
    kernel = ".ts.params['params']['Dense_0']['kernel']"
    assert not np.array_equal(final[kernel], resumed.crashed["checkpoint"][kernel])
    # compare.py groups the run under its algorithm, on Atari's domain, wherever it lies
    (run,) = compare.load_runs([resumed.dir])
    assert (run["algorithm"], run["task"], run["domain"]) == \
        ("pqn_atari", "LunarLander-v3", "atari")


def test_eval_mode_on_the_lander_run(resumed):
    result = pqn.evaluate_run(resumed.dir, 3)
    saved = json.loads((resumed.dir / "eval.json").read_text())
    assert saved == result and saved["episodes"] == 3 and saved["epsilon"] == 0.0
    assert [(s["seed"], s["update"]) for s in saved["seeds"]] == [(3, 8), (4, 8)]
    for s in saved["seeds"]:
        assert len(s["returns"]) == 3 and np.isfinite(s["returns"]).all()
        assert s["mean"] == pytest.approx(np.mean(s["returns"]))
        assert s["std"] == pytest.approx(np.std(s["returns"]))
        assert s["human_normalized"] is None  # no human score for LunarLander
    assert saved["mean"] == pytest.approx(np.mean([s["mean"] for s in saved["seeds"]]))
    with pytest.raises(pqn.ConfigError, match="^eval.episodes must be a positive integer"):
        pqn.evaluate_run(resumed.dir, 0)
    with pytest.raises(pqn.ConfigError, match=r"^eval.epsilon must lie in \[0, 1\]"):
        pqn.evaluate_run(resumed.dir, 3, 1.5)


def fake_run(run_dir, *overrides, greedy_action=None):
    """A run directory with config.yaml and untrained parameters (`greedy_action`: the Q-head
    set so that the greedy policy always takes that action)."""
    import yaml

    cfg = compose("pqn_atari", list(overrides))
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg))
    info = pqn.env_info(cfg)
    network = pqn.QNetwork(info.num_actions, image=True)
    params = jax.jit(network.init)(jax.random.PRNGKey(0), np.zeros((1,) + info.obs_shape, np.uint8))
    if greedy_action is not None:
        head = params["params"]["Dense_0"]
        head["kernel"] = jax.numpy.zeros_like(head["kernel"])
        head["bias"] = jax.numpy.zeros_like(head["bias"]).at[greedy_action].set(1.0)
    pqn.save_params(SimpleNamespace(params=jax.tree.map(lambda x: x[None], params)), cfg,
                    run_dir, update=0)
    return cfg


def test_eval_plays_whole_games_across_lives_in_the_training_settings(tmp_path):
    """A policy that never presses FIRE in Breakout: with the training's episodic life, envpool
    serves again after each life loss, so every game ends by game over after all five lives
    (with episodic life off it would stall at the first lost life until the time limit)."""
    fake_run(tmp_path, "env=Breakout-v5", "seed=2", "env_kwargs.max_episode_steps=3000",
             greedy_action=0)
    result = pqn.evaluate_run(tmp_path, 2)
    assert result["env_kwargs"]["episodic_life"] is True and result["env_backend"] == "envpool"
    (seed,) = result["seeds"]
    assert seed["seed"] == 2 and seed["update"] == 0 and seed["returns"] == [0.0, 0.0]
    assert max(seed["steps"]) < 1000  # game over long before the 3000-step limit


def test_eval_scores_raw_points_with_reward_clipping_on(tmp_path):
    fake_run(tmp_path, "env=SpaceInvaders-v5", "env_kwargs.max_episode_steps=300")
    result = pqn.evaluate_run(tmp_path, 2, eps=1.0)  # uniformly random actions
    assert result["env_kwargs"]["reward_clip"] is True and result["epsilon"] == 1.0
    (seed,) = result["seeds"]
    assert all(r % 5 == 0 for r in seed["returns"]) and max(seed["returns"]) >= 5  # invaders
    assert seed["human_normalized"] == pytest.approx(
        (seed["mean"] - 148.0) / (1668.7 - 148.0))


def test_learning_curve_png(resumed, tmp_path):
    path = resumed.dir / "learning_curve.png"  # written at the end of training
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    path.unlink()
    out = subprocess.run([sys.executable, str(ROOT / "purejaxql" / "pqn_atari.py"), "mode=plot",
                          f"run_dir={resumed.dir}"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (resumed.dir / ".hydra" / "plot" / "overrides.yaml").exists()  # not over training's
    with pytest.raises(pqn.ConfigError, match="holds no metrics.csv"):
        pqn.plot_run(tmp_path)


def test_resume_run_dir_shorthand_trains_with_the_runs_own_config(tmp_path):
    """`resume=<run dir>` needs no repeat of the original command: the settings come from
    config.yaml, resume-free ones from the command line, any other given must agree."""
    import yaml

    assert pqn.expand_resume(["resume=runs/x"]) == ["run_dir=runs/x", "resume=true"]
    assert pqn.expand_resume(["resume=true"]) == ["resume=true"]
    saved = compose("pqn_atari", LANDER)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    given = [f"run_dir={tmp_path}", "resume=true", "checkpoint_every=3", "wandb.mode=offline",
             "env=LunarLander-v3"]
    config = pqn.resumed_config(tmp_path, compose("pqn_atari", given), given)
    assert config["checkpoint_every"] == 3 and config["wandb"]["mode"] == "offline"
    assert config["resume"] is True and config["run_dir"] == str(tmp_path)
    assert pqn.config_difference(saved, config) is None
    bad = given + ["alg.lr=0.001"]
    with pytest.raises(pqn.ConfigError, match=r"alg.lr is 0.00025 in the run's config.yaml but 0.001 now; a resumed run trains"):
        pqn.resumed_config(tmp_path, compose("pqn_atari", bad), bad)
    with pytest.raises(pqn.ConfigError, match="holds no config.yaml"):
        pqn.resumed_config(tmp_path / "nothing", compose("pqn_atari", given), given)
    proc = subprocess.run([sys.executable, str(ROOT / "purejaxql" / "pqn_atari.py"),
                           f"resume={tmp_path / 'nothing'}"], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode != 0 and "it holds no config.yaml" in proc.stderr, proc.stderr[-2000:]
