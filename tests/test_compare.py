"""purejaxql.compare on hand-written run directories with known answers."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from purejaxql import compare
from purejaxql.pqn_playground import METRIC_FIELDS

ROOT = Path(__file__).resolve().parent.parent


def make_run(run_dir: Path, env, curves: dict, algorithm=None, steps_per_eval=1000,
             seconds_per_eval=2.0):
    """A run dir like the training scripts write; curves maps seed -> eval returns per eval."""
    run_dir.mkdir(parents=True)
    config = {"env": env, "seed": min(curves), "num_seeds": len(curves)}
    if algorithm:
        config["algorithm"] = algorithm
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    n = len(next(iter(curves.values())))
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, METRIC_FIELDS)
        writer.writeheader()
        for i in range(n):  # one row per seed per evaluation, interleaved as RunLogger writes them
            for seed, returns in curves.items():
                row = {k: 0.0 for k in METRIC_FIELDS}
                row.update(seed=seed, update=i + 1, env_steps=(i + 1) * steps_per_eval,
                           wall_time=(i + 1) * seconds_per_eval, eval_return=returns[i])
                writer.writerow(row)
    name = env["name"] if isinstance(env, dict) else env
    finals = [c[-1] for c in curves.values()]
    (run_dir / "summary.json").write_text(json.dumps(
        {"env": name, "seeds": list(curves), "final_eval_return": finals}))
    return run_dir


@pytest.fixture
def tree(tmp_path):
    runs = tmp_path / "runs"
    make_run(runs / "pqn_playground" / "CheetahRun" / "a", {"name": "CheetahRun"},
             {0: [10, 100, 500], 1: [20, 200, 700]})
    make_run(runs / "pqn_playground" / "CheetahRun" / "b", {"name": "CheetahRun"},
             {2: [30, 300, 600]})
    make_run(runs / "pqn_playground" / "WalkerWalk" / "a", {"name": "WalkerWalk"},
             {0: [1, 2, 800], 1: [1, 2, 900]})
    make_run(runs / "other" / "CheetahRun" / "a", {"name": "CheetahRun"},
             {0: [5, 50, 250], 1: [5, 60, 350]}, algorithm="sac")
    make_run(runs / "pqn_minatar" / "Breakout-MinAtar" / "a", "Breakout-MinAtar",
             {0: [0, 1, 4], 1: [0, 2, 8], 2: [1, 3, 6]})
    return runs


def test_load_runs_and_final_returns(tree):
    runs = compare.load_runs([tree])
    assert len(runs) == 5
    found = {(r["algorithm"], r["task"], r["domain"]) for r in runs}
    assert found == {("pqn_playground", "CheetahRun", "dm_control"),
                     ("pqn_playground", "WalkerWalk", "dm_control"),
                     ("sac", "CheetahRun", "dm_control"),
                     ("pqn_minatar", "Breakout-MinAtar", "minatar")}
    finals = compare.final_returns(runs)
    assert sorted(finals[("CheetahRun", "pqn_playground")]) == [500, 600, 700]
    assert list(finals[("CheetahRun", "sac")]) == [250, 350]
    assert list(finals[("Breakout-MinAtar", "pqn_minatar")]) == [4, 8, 6]
    labelled = compare.load_runs([tree / "other"], {str(tree / "other"): "MySAC"})
    assert labelled[0]["algorithm"] == "MySAC"


def test_bootstrap_ci():
    assert compare.bootstrap_ci(np.full(5, 3.5)) == (3.5, 3.5)
    x = np.random.default_rng(1).normal(10, 2, size=8)
    lo, hi = compare.bootstrap_ci(x)
    assert lo < x.mean() < hi
    idx = np.random.default_rng(compare.RNG_SEED).integers(0, 8, size=(10_000, 8))
    expected = np.percentile(x[idx].mean(axis=1), [2.5, 97.5])
    np.testing.assert_allclose((lo, hi), expected)
    assert compare.bootstrap_ci(x) == (lo, hi)  # reproducible


def test_iqm():
    x = np.array([100.0, -50, 3, 1, 4, 2, 1000, -7])  # sorted: -50 -7 1 2 3 4 100 1000
    assert compare.iqm(x) == pytest.approx((1 + 2 + 3 + 4) / 4)
    y = np.random.default_rng(2).normal(size=37)
    assert compare.iqm(y) == pytest.approx(stats.trim_mean(y, 0.25))


def test_stratified_bootstrap_resamples_within_tasks():
    # constant scores within each task: any within-task resample gives the same pool
    scores = {"a": np.full(3, 0.2), "b": np.full(5, 0.8)}  # pool: 3 x 0.2, 5 x 0.8
    m, lo, hi = compare.stratified_bootstrap_iqm(scores)
    expected = stats.trim_mean(np.r_[np.full(3, 0.2), np.full(5, 0.8)], 0.25)
    assert m == pytest.approx(expected) and lo == pytest.approx(m) and hi == pytest.approx(m)
    # random data: the CI contains the point estimate and is reproducible
    rng = np.random.default_rng(3)
    scores = {"a": rng.uniform(size=5), "b": rng.uniform(1, 2, size=5)}
    m, lo, hi = compare.stratified_bootstrap_iqm(scores)
    assert lo <= m <= hi and lo < hi
    assert compare.stratified_bootstrap_iqm(scores) == (m, lo, hi)


def test_report_and_curves(tree, tmp_path):
    runs = compare.load_runs([tree])
    out = tmp_path / "report"
    text = compare.write_report(runs, out, {"Breakout-MinAtar": 10}).read_text()
    lo, hi = compare.bootstrap_ci(np.array([500.0, 700, 600]))
    assert f"| CheetahRun | pqn_playground | 600.00 | [{lo:.2f}, {hi:.2f}] | 3 |" in text
    assert "| CheetahRun | sac | 300.00 |" in text
    assert "| WalkerWalk | pqn_playground | 850.00 |" in text
    assert "| Breakout-MinAtar | pqn_minatar | 6.00 |" in text
    # dm_control: sac ran CheetahRun only, so both IQMs are over CheetahRun (pqn_playground's
    # WalkerWalk left out, and said so): pqn 0.5 0.7 0.6 (trimming 25% of 3 removes none)
    lo, hi = compare.stratified_bootstrap_iqm({"CheetahRun": np.array([0.5, 0.7, 0.6])})[1:]
    assert f"| dm_control | pqn_playground | 0.600 | [{lo:.3f}, {hi:.3f}] | 1 | 3 |" in text
    assert "| dm_control | sac | 0.300 | " in text
    assert "dm_control: over the 1 task(s) every algorithm has a score on; left out WalkerWalk." in text
    assert "more than one run directory" not in text
    assert "| minatar | pqn_minatar | 0.600 |" in text  # 4 8 6 / 10 -> IQM of 3 = 0.6
    assert "| CheetahRun | dm_control | 1000 |" in text
    assert "| Breakout-MinAtar | minatar | 10 |" in text
    pngs = compare.plot_curves(runs, out)
    assert {p.name for p in pngs} == {"curves_CheetahRun.png", "curves_WalkerWalk.png",
                                      "curves_Breakout-MinAtar.png"}
    assert all(p.stat().st_size > 1000 for p in pngs)


def test_max_score_defaults_to_best_run(tree):
    runs = compare.load_runs([tree])
    maxes = compare.max_scores(runs, compare.final_returns(runs))
    assert maxes == {"CheetahRun": 1000.0, "WalkerWalk": 1000.0, "Breakout-MinAtar": 8.0}


def test_cli_on_parent_folder(tree, tmp_path):
    out = tmp_path / "cli_report"
    result = subprocess.run(
        [sys.executable, "-m", "purejaxql.compare", str(tree), "--out", str(out),
         "--max-score", "Breakout-MinAtar=10", "--label", f"{tree / 'other'}=MySAC"],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    text = (out / "report.md").read_text()
    assert "| CheetahRun | MySAC | 300.00 |" in text
    assert "| Breakout-MinAtar | pqn_minatar | 6.00 |" in text
    assert (out / "curves_CheetahRun.png").stat().st_size > 0


def test_late_mean_per_seed(tmp_path):
    """--late K scores each seed by the mean of its last K evaluations (a plain loop as reference)."""
    rng = np.random.default_rng()
    curves = {s: rng.normal(100, 50, size=7).round(3).tolist() for s in range(4)}
    runs = compare.load_runs([make_run(tmp_path / "r", {"name": "CheetahRun"}, curves)])
    for late in (1, 3, 7, 20):  # 20 > evaluations: a seed averages all it has
        expected = []
        for returns in curves.values():
            tail = returns[max(0, len(returns) - late):]
            expected.append(sum(tail) / len(tail))
        (got,) = compare.final_returns(runs, late).values()
        np.testing.assert_allclose(got, expected, rtol=1e-6)
    with pytest.raises(ValueError, match="at least 1"):
        compare.final_returns(runs, 0)
    # rows with no return (NaN: no game ended in that logging chunk) are skipped
    holes = make_run(tmp_path / "holes", "Pong-v5", {0: [1.0, np.nan, 3.0, np.nan], 1: [np.nan] * 4})
    (scores,) = compare.final_returns(compare.load_runs([holes]), 2).values()
    assert scores[0] == 2.0 and np.isnan(scores[1])
    text = compare.write_report(runs, tmp_path / "report", late=3).read_text()
    mean3 = np.mean([np.mean(c[-3:]) for c in curves.values()])
    assert "## Mean of each seed's last 3 eval returns" in text
    assert f"| CheetahRun | {runs[0]['algorithm']} | {mean3:.2f} |" in text
    assert "IQM of max-normalised mean of the last 3 eval returns" in text


def test_cli_late(tree, tmp_path):
    def cli(*extra):
        return subprocess.run([sys.executable, "-m", "purejaxql.compare", str(tree / "other"),
                               "--out", str(tmp_path / "late"), *extra],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
    result = cli("--late", "2")
    assert result.returncode == 0, result.stderr
    # sac seeds: mean(50, 250) = 150 and mean(60, 350) = 205 -> 177.5
    assert "| CheetahRun | sac | 177.50 |" in (tmp_path / "late" / "report.md").read_text()
    result = cli("--late", "0")
    assert result.returncode != 0 and "--late must be at least 1" in result.stderr


def test_seeds_without_a_score_are_left_out_and_listed(tmp_path):
    """A seed whose rows hold no finite return (pqn_atari.py logs NaN where no game ended) is left
    out of the mean, CI, max score, IQM and curves, and the report says which runs lost seeds."""
    nan = np.nan
    runs_dir = tmp_path / "runs"
    make_run(runs_dir / "pqn_atari" / "Pong-v5" / "a", "Pong-v5",
             {0: [1.0, nan, 3.0, nan], 1: [nan] * 4, 2: [2.0, 4.0, 6.0, 8.0]})
    make_run(runs_dir / "dqn_atari" / "Pong-v5" / "a", "Pong-v5", {0: [nan] * 4},
             algorithm="dqn_atari")
    runs = compare.load_runs([runs_dir])
    finals = compare.final_returns(runs)
    assert compare.max_scores(runs, finals) == {"Pong-v5": 8.0}
    text = compare.write_report(runs, tmp_path / "report").read_text()
    lo, hi = compare.bootstrap_ci(np.array([3.0, 8.0]))
    assert f"| Pong-v5 | pqn_atari | 5.50 | [{lo:.2f}, {hi:.2f}] | 2 of 3 |" in text
    assert "| Pong-v5 | dqn_atari | - | - | 0 of 1 |" in text
    # IQM of the two finite scores 3/8 and 8/8 (trimming 25% of two values removes none)
    assert f"| atari | pqn_atari | {np.mean([3 / 8, 1.0]):.3f} |" in text
    assert "| atari | dqn_atari |" not in text
    assert "Pong-v5 / pqn_atari (1 of 3)" in text and "Pong-v5 / dqn_atari (1 of 1)" in text
    # the few-seeds note counts scored seeds and names only groups that have some
    assert "Fewer than 3 seeds (Pong-v5 / pqn_atari (2)): " in text
    assert "nan" not in text.lower()
    steps, _, mean, ci = compare._curve(runs, "Pong-v5", "pqn_atari")
    assert np.isfinite(mean).all() and np.isfinite(ci).all()
    np.testing.assert_allclose(mean, [1.5, 4.0, 4.5, 8.0])


def test_env_steps_column_and_unequal_budgets(tmp_path):
    """The table says at which env steps each task/algorithm was scored, and the report names the
    tasks whose scores were taken at budgets more than 5% apart (here a run cut short)."""
    runs_dir = tmp_path / "runs"
    make_run(runs_dir / "pqn_playground" / "CheetahRun" / "a", {"name": "CheetahRun"},
             {0: [1, 2, 3, 4], 1: [2, 3, 4, 5]}, steps_per_eval=1000)
    make_run(runs_dir / "ppo" / "CheetahRun" / "a", {"name": "CheetahRun"}, {0: [1, 2]},
             algorithm="ppo", steps_per_eval=1000)  # cut short at 2000 of 4000 steps
    make_run(runs_dir / "ppo" / "WalkerRun" / "a", {"name": "WalkerRun"}, {0: [1, 2, 3, 4]},
             algorithm="ppo", steps_per_eval=1010)  # 4040 against 4000: within 5%
    make_run(runs_dir / "pqn_playground" / "WalkerRun" / "a", {"name": "WalkerRun"},
             {0: [1, 2, 3, 4]}, steps_per_eval=1000)
    make_run(runs_dir / "pqn_atari" / "Pong-v5" / "a", "Pong-v5",
             {0: [1.0, 2.0, np.nan], 1: [1.0, np.nan, np.nan]})  # last finite rows: 2000, 1000
    runs = compare.load_runs([runs_dir])
    budgets = compare.final_steps(runs)
    np.testing.assert_array_equal(budgets["Pong-v5", "pqn_atari"], [2000, 1000])
    text = compare.write_report(runs, tmp_path / "report").read_text()
    assert "| seeds | env steps |" in text
    assert "| CheetahRun | pqn_playground | 4.50 |" in text and text.count("| 2 | 4k |") == 1
    assert "| CheetahRun | ppo | 2.00 |" in text and "| 1 | 2k |" in text
    assert "| 2 | 1k-2k |" in text  # Pong's two seeds were scored at different steps
    assert compare.unequal_budgets(budgets) == [
        "CheetahRun (ppo 2k, pqn_playground 4k)", "Pong-v5 (pqn_atari 1k-2k)"]
    assert [compare._count(n) for n in (512, 4040, 49152000, 5e7, 1.5e9, 999.6, 999500)] == [
        "512", "4.04k", "49.2M", "50M", "1.5B", "1k", "1M"]
    assert "not at an equal budget: CheetahRun (ppo 2k, pqn_playground 4k); Pong-v5" in text


def test_iqm_only_over_tasks_every_algorithm_has(tmp_path):
    """Pooled over all its tasks, an algorithm run on an extra easy task would look better than one
    that was not: the IQM of each algorithm in a domain is over the tasks all of them have."""
    runs = tmp_path / "runs"
    make_run(runs / "a" / "CheetahRun" / "r", {"name": "CheetahRun"}, {0: [100, 200], 1: [100, 400]},
             algorithm="a")
    make_run(runs / "a" / "CartpoleBalance" / "r", {"name": "CartpoleBalance"},
             {0: [900, 1000], 1: [900, 1000]}, algorithm="a")
    make_run(runs / "b" / "CheetahRun" / "r", {"name": "CheetahRun"}, {0: [100, 300], 1: [100, 500]},
             algorithm="b")
    text = compare.write_report(compare.load_runs([runs]), tmp_path / "report").read_text()
    assert "| dm_control | a | 0.300 | " in text  # 0.2, 0.4; not 0.7 with CartpoleBalance's 1.0s
    assert "| dm_control | b | 0.400 | " in text
    assert "left out CartpoleBalance." in text
    # algorithms with no task in common: each IQM over its own tasks, flagged as not comparable
    make_run(runs / "c" / "WalkerWalk" / "r", {"name": "WalkerWalk"}, {0: [1, 100]}, algorithm="c")
    text = compare.write_report(compare.load_runs([runs / "b", runs / "c"]),
                                tmp_path / "report2").read_text()
    assert "| dm_control | b | 0.400 | " in text and "| dm_control | c | 0.100 | " in text
    assert "the algorithms share no task" in text


def test_a_seed_in_two_run_directories_is_named_in_the_report(tree, tmp_path):
    """The same seed of the same task and algorithm in two run directories (e.g. a run repeated
    under another name) counts twice in the statistics: the report says so."""
    make_run(tree / "pqn_playground" / "CheetahRun" / "again", {"name": "CheetahRun"},
             {1: [20, 200, 700]})
    runs = compare.load_runs([tree])
    assert compare.repeated_seeds(runs) == ["CheetahRun / pqn_playground seed 1 (2 runs)"]
    text = compare.write_report(runs, tmp_path / "report").read_text()
    assert "Seeds found in more than one run directory" in text
    assert "CheetahRun / pqn_playground seed 1 (2 runs)." in text


def test_few_seeds_are_named_in_the_report(tree, tmp_path):
    """With under 3 seeds a bootstrap CI cannot show spread it has not seen: the report says so,
    naming the groups (all of them in one phrase when every group has too few)."""
    runs = compare.load_runs([tree])
    text = compare.write_report(runs, tmp_path / "r1").read_text()
    # the tree: pqn CheetahRun 3 seeds (a and b), WalkerWalk 2, sac CheetahRun 2, Breakout 3
    assert ("Fewer than 3 seeds (CheetahRun / sac (2), WalkerWalk / pqn_playground (2)): "
            "a bootstrap over seeds") in text
    text = compare.write_report(compare.load_runs([tree / "pqn_playground" / "CheetahRun" / "a"]),
                                tmp_path / "r2").read_text()
    assert "Fewer than 3 seeds (every task and algorithm)" in text
    text = compare.write_report(compare.load_runs([tree / "pqn_minatar"]), tmp_path / "r3").read_text()
    assert "Fewer than 3 seeds" not in text
