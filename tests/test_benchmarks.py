"""Smoke runs of the benchmark scripts with tiny settings on CPU, so that a change to a training
script's API breaks here rather than on the GPU machine (where a session's minutes are few).
Deselected by default (a few minutes); run before a GPU session with `pytest -m benchmarks`."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

pytestmark = pytest.mark.benchmarks


def run(*args, timeout=900, env=None):
    result = subprocess.run([*args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                            env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})))
    assert result.returncode == 0, (result.stdout[-2000:], result.stderr[-3000:])
    return result.stdout


def test_ablate_targets_on_pendulum(tmp_path):
    out = tmp_path / "ablate.json"
    stdout = run(sys.executable, "benchmarks/ablate_targets.py", "--pendulum", "--seeds", "2",
                 "--out", str(out), "alg.num_envs=16", "alg.num_steps=8", "alg.num_minibatches=2",
                 "alg.total_timesteps=512", "num_evals=2")
    rows = json.loads(out.read_text())
    assert [(r["bootstrap"], r["truncation"]) for r in rows] == [
        ("greedy", "bootstrap"), ("executed", "bootstrap"), ("greedy", "terminal"),
        ("executed", "terminal")]
    assert all(len(r["per_seed"]) == 2 and r["mean"] == r["mean"] for r in rows)
    # the late mean averages each seed over the last evaluations (here both of the two: --late
    # defaults to 3), and each variant's is compared with the first's seed by seed
    late0 = np.mean(rows[0]["history"], axis=0)
    for i, r in enumerate(rows):
        assert len(r["history"]) == 2 and [round(x, 1) for x in r["history"][-1]] == r["per_seed"]
        late = np.mean(r["history"], axis=0)
        assert r["late_evals"] == 2 and r["late_per_seed"] == pytest.approx(late, abs=0.051)
        assert r["late_mean"] == pytest.approx(late.mean())
        assert r["late_se"] == pytest.approx(late.std(ddof=1) / np.sqrt(2))
        if i == 0:
            assert r["late_diff"] is None
        else:
            assert r["late_diff"] == pytest.approx((late - late0).mean())
            assert r["late_diff_se"] == pytest.approx((late - late0).std(ddof=1) / np.sqrt(2))
    assert "| greedy | bootstrap |" in stdout
    # one progress line per evaluation and variant, the last one the row's final return
    assert sum("env steps (" in line for line in stdout.splitlines()) == 2 * 4
    # one file per variant (as from one process each), combined: the same table
    parts = []
    for i, r in enumerate(rows):
        parts.append(tmp_path / f"part{i}.json")
        parts[-1].write_text(json.dumps([r]))
    combined = tmp_path / "combined.json"
    table = run(sys.executable, "benchmarks/ablate_targets.py", "--out", str(combined),
                "--combine", *map(str, parts))
    assert json.loads(combined.read_text()) == rows
    assert table.strip() == stdout.split("\n\n")[-1].strip()
    stdout = run(sys.executable, "benchmarks/ablate_targets.py", "--pendulum", "--seeds", "1",
                 "--variants", "executed:terminal", "--late", "1", "--out", str(out),
                 "alg.num_envs=16", "alg.num_steps=8", "alg.num_minibatches=2",
                 "alg.total_timesteps=512", "num_evals=2")
    rows = json.loads(out.read_text())
    assert [(r["bootstrap"], r["truncation"]) for r in rows] == [("executed", "terminal")]
    progress = [line for line in stdout.splitlines() if "env steps (" in line]
    assert len(progress) == 2 and progress[-1].startswith("executed/terminal 512 env steps")
    assert progress[-1].endswith(f"eval return {rows[0]['per_seed']}")
    # --late 1: the late mean is the final evaluation
    assert rows[0]["late_evals"] == 1 and rows[0]["late_per_seed"] == rows[0]["per_seed"]
    bad = subprocess.run([sys.executable, "benchmarks/ablate_targets.py", "--late", "0"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "--late must be at least 1" in bad.stderr


def test_playground_speed_raw_and_end_to_end(tmp_path):
    out = tmp_path / "bench.json"
    run(sys.executable, "benchmarks/playground_speed.py", "--tasks", "CartpoleBalance",
        "--impls", "jax", "--actions", "uniform", "noise", "--num-envs", "4", "--steps", "3",
        "--e2e-updates", "1",
        "--e2e-overrides", "alg.num_envs=8", "alg.num_steps=2", "alg.num_minibatches=1",
        "alg.num_eval_envs=4", "alg.actor_hidden=[16]", "alg.critic_hidden=[16]",
        "--out", str(out))
    result = json.loads(out.read_text())
    assert [r["actions"] for r in result["raw"]] == ["uniform", "noise"]
    for raw in result["raw"]:
        assert "error" not in raw and raw["steps_per_s"] > 0
    (e2e,) = result["e2e"]
    assert e2e["steps_per_s"] > 0 and result["e2e_impl"] == ["jax"]


def test_atari_backends():
    stdout = run(sys.executable, "benchmarks/atari_backends.py", "--envs", "2", "--steps", "5",
                 "--threads", "1")
    assert any(line.startswith("| 2 | ") for line in stdout.splitlines()), stdout  # a measured row


def test_atari_interface_check():
    stdout = run(sys.executable, "benchmarks/atari_interface_check.py", "--envs", "4", "--steps",
                 "300", "--threads", "1", "--interfaces", "xla", "callback")
    for interface in ("xla", "callback"):  # on CPU both return exactly the envs' own outputs
        assert f"| {interface} | yes | 0 | " in stdout, stdout


def test_simplified_speed_minatar_pair(tmp_path):
    out = tmp_path / "pair.json"
    run(sys.executable, "benchmarks/simplified_speed.py", "--pairs", "minatar", "--out", str(out),
        "--extra", "alg.total_timesteps=16384", "alg.num_envs=16", "alg.num_steps=8",
        "alg.num_minibatches=2", "alg.num_eval_envs=8", "num_evals=3")
    pair = json.loads(out.read_text())["pairs"]["minatar"]
    assert pair["full"]["steps_per_s"] > 0 and pair["simplified"]["steps_per_s"] > 0, pair
    assert pair["speedup"] > 0


def test_minatar_baselines_runs_every_algorithm_and_reports(tmp_path):
    stdout = run("bash", "benchmarks/minatar_baselines.sh", str(tmp_path / "out"),
                 "alg.num_envs=8", "alg.num_steps=4", "num_evals=2",  # DQN learns from step 5000
                 env=dict(GAMES="Breakout-MinAtar", SEEDS="1", STEPS="8192", PYTHON=sys.executable))
    for alg in ("pqn_minatar", "dqn_minatar", "ppo_minatar"):
        assert (tmp_path / "out" / alg / "Breakout-MinAtar" / "summary.json").exists(), stdout
    assert (tmp_path / "out" / "report" / "report.md").exists()
    assert "exited with status" not in stdout


def test_playground_baselines_runs_every_algorithm_skips_finished_runs_and_reports(tmp_path):
    out = tmp_path / "out"
    env = dict(TASKS="CartpoleBalance", SEEDS="0 1", STEPS="80", NUM_EVALS="2", PPO_EVALS="1",
               PPO_RESETS="0", PYTHON=sys.executable,
               EXTRA_pqn_playground="alg.num_envs=8 alg.num_steps=5 alg.num_minibatches=2 "
                                    "alg.num_eval_envs=4 alg.actor_hidden=[16] alg.critic_hidden=[16]",
               EXTRA_td3_playground="alg.num_envs=8 alg.batch_size=16 alg.buffer_size=64 "
                                    "alg.num_updates=1 alg.learning_starts=3 alg.num_eval_envs=4 "
                                    "alg.actor_hidden=[16] alg.critic_hidden=[16]",
               EXTRA_ppo_playground="ppo.num_envs=8 ppo.batch_size=8 ppo.num_minibatches=2 "
                                    "ppo.unroll_length=5 ppo.num_updates_per_batch=1 "
                                    "ppo.num_eval_envs=4 ppo.episode_length=100 "
                                    "ppo.network_factory.policy_hidden_layer_sizes=[16] "
                                    "ppo.network_factory.value_hidden_layer_sizes=[16]")
    stdout = run("bash", "benchmarks/playground_baselines.sh", str(out), "env.impl=jax",
                 timeout=1800, env=env)
    # PQN trains both seeds vmapped in one run, PPO and TD3 one run per seed
    runs = {"pqn_playground": ["s0-1"], "ppo_playground": ["s0", "s1"], "td3_playground": ["s0", "s1"]}
    for alg, names in runs.items():
        assert sorted(p.name for p in (out / alg / "CartpoleBalance").iterdir()) == names, alg
        seeds = set()
        for name in names:
            run_dir = out / alg / "CartpoleBalance" / name
            summary = json.loads((run_dir / "summary.json").read_text())
            assert summary["env_steps"] == 80, (alg, summary)
            with open(run_dir / "metrics.csv") as f:
                seeds |= {int(r["seed"]) for r in csv.DictReader(f)}
        assert seeds == {0, 1}, (alg, seeds)
    report = (out / "report" / "report.md").read_text()
    assert "exited with status" not in stdout
    rows = [line for line in report.splitlines() if line.startswith("| CartpoleBalance |")
            and "_playground |" in line]  # the final-return table (the max-score table has no algorithm)
    assert len(rows) == 3 and all(line.split("|")[5].strip() == "2" for line in rows), report
    # a second call finds every run done and only rebuilds the report
    again = run("bash", "benchmarks/playground_baselines.sh", str(out), timeout=600, env=env)
    assert again.count("done before, skipped") == 5, again
    # vmapped seeds must be consecutive: refused before any run starts
    bad = subprocess.run(["bash", "benchmarks/playground_baselines.sh", str(tmp_path / "bad")],
                         capture_output=True, text=True, env={**os.environ, **env, "SEEDS": "0 2"})
    assert bad.returncode == 2 and "must be consecutive" in bad.stdout, bad


def test_playground_speed_action_distributions():
    import importlib.util

    import jax

    spec = importlib.util.spec_from_file_location("playground_speed", ROOT / "benchmarks/playground_speed.py")
    speed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(speed)
    key = jax.random.PRNGKey(np.random.randint(2**31))
    uniform = np.asarray(speed.random_actions("uniform", key, (200_000,)))
    noise = np.asarray(speed.random_actions("noise", key, (200_000,)))
    assert uniform.min() >= -1 and uniform.max() <= 1 and abs(uniform.var() - 1 / 3) < 0.01
    assert noise.min() == -1 and noise.max() == 1
    assert abs(np.mean(np.abs(noise) == 1) - 0.3173) < 0.01  # P(|N(0, 1)| >= 1)
    with pytest.raises(ValueError, match="uniform"):
        speed.random_actions("bang", key, (2,))
