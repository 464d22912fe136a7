"""Compare training runs: final-return table, per-domain IQM (rliable-style) and learning curves.

    python -m purejaxql.compare runs/pqn_playground runs/other_algo/CheetahRun/... --out report \
        [--max-score CheetahRun=1000] [--label runs/other_algo=MyAlgo] [--late 3]

Each argument is a run directory written by a training script (config.yaml, metrics.csv,
summary.json; one metrics row per evaluation point per seed) or a folder above such directories.
Writes report.md (mean final return with a 95% percentile-bootstrap CI over seeds per task and
algorithm; IQM of max-normalised final scores per domain with stratified-bootstrap 95% CIs) and
curves_<task>.png (mean eval return +- 95% CI vs env steps and vs wall-clock seconds).
A seed's score is its last evaluation, or with --late K the mean of its last K evaluations: one
evaluation is noisy, and a seed that dips at the very end then weighs less.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

N_BOOT = 10_000
RNG_SEED = 0
DM_CONTROL_MAX = 1000.0
FEW_SEEDS = 3  # below this many scored seeds the report says its intervals understate uncertainty
DM_CONTROL_TASKS = frozenset(
    "AcrobotSwingup AcrobotSwingupSparse BallInCup CartpoleBalance CartpoleBalanceSparse "
    "CartpoleSwingup CartpoleSwingupSparse CheetahRun FingerSpin FingerTurnEasy FingerTurnHard "
    "FishSwim HopperHop HopperStand HumanoidRun HumanoidStand HumanoidWalk PendulumSwingup "
    "PointMass ReacherEasy ReacherHard SwimmerSwimmer6 WalkerRun WalkerStand WalkerWalk".split())


def _read_yaml(path: Path) -> dict:
    import yaml

    return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}


def _playground_domain(task: str, config: dict) -> str:
    declared = config.get("domain") or config["env"].get("domain")
    if declared:
        return str(declared)
    if task in DM_CONTROL_TASKS:
        return "dm_control"
    try:
        from mujoco_playground._src import dm_control_suite, locomotion, manipulation

        for name, module in (("dm_control", dm_control_suite), ("locomotion", locomotion),
                             ("manipulation", manipulation)):
            if task in module.ALL_ENVS:
                return name
        return "other"
    except Exception:  # mujoco_playground missing or broken: still report, under 'other'
        return "other"


def _algorithm_from_path(run_dir: Path) -> str:
    parts = run_dir.resolve().parts
    if "runs" in parts[:-1]:
        return parts[parts.index("runs") + 1]
    named = [p for p in parts if p.startswith("pqn_")]
    return named[-1] if named else (parts[-3] if len(parts) >= 3 else "unknown")


def _find_run_dirs(paths) -> list[Path]:
    found = []
    for p in map(Path, paths):
        if not p.exists():
            raise SystemExit(f"No such run directory: {p}")
        hits = [p] if (p / "metrics.csv").exists() else sorted(m.parent for m in p.rglob("metrics.csv"))
        if not hits:
            raise SystemExit(f"No metrics.csv in or below {p}")
        found += [h for h in hits if h not in found]
    return found


def load_runs(paths, labels: dict | None = None) -> list[dict]:
    """One dict per run directory: dir, algorithm, task, domain and metrics (column -> array)."""
    labels = {Path(k).resolve(): v for k, v in (labels or {}).items()}
    runs = []
    for run_dir in _find_run_dirs(paths):
        config = _read_yaml(run_dir / "config.yaml")
        summary_path = run_dir / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        with open(run_dir / "metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            continue
        metrics = {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
                   for k in rows[0]}
        here = run_dir.resolve()
        label = next((labels[d] for d in (here, *here.parents) if d in labels), None)
        algorithm = (label or summary.get("algorithm") or config.get("algorithm")
                     or _algorithm_from_path(run_dir))
        env = config.get("env", summary.get("env", run_dir.parent.name))
        if isinstance(env, dict):
            task, domain = env["name"], _playground_domain(env["name"], config)
        else:
            task = str(env)
            domain = "minatar" if ("minatar" in algorithm.lower() or "minatar" in task.lower()) \
                else "atari"
        runs.append(dict(dir=run_dir, algorithm=str(algorithm), task=task, domain=domain,
                         metrics=metrics))
    return runs


def _scored_rows(runs):
    """Per seed, in order of appearance: ((task, algorithm), eval returns, env steps) of its rows
    that hold a finite return (pqn_atari.py logs NaN where no game ended in a chunk)."""
    for run in runs:
        m = run["metrics"]
        for seed in dict.fromkeys(m["seed"]):
            rows = (m["seed"] == seed) & ~np.isnan(m["eval_return"])
            yield (run["task"], run["algorithm"]), m["eval_return"][rows], m["env_steps"][rows]


def repeated_seeds(runs) -> list[str]:
    """'task / algorithm seed s (k runs)' for every seed that appears in more than one run
    directory of the same task and algorithm: each counts as a seed of its own in the
    statistics, which is right only if the runs differ on purpose (give them --labels)."""
    dirs = defaultdict(set)
    for run in runs:
        for seed in np.unique(run["metrics"]["seed"]):
            dirs[run["task"], run["algorithm"], int(seed)].add(run["dir"])
    return [f"{task} / {alg} seed {seed} ({len(d)} runs)"
            for (task, alg, seed), d in sorted(dirs.items()) if len(d) > 1]


def final_returns(runs, late: int = 1) -> dict:
    """(task, algorithm) -> array of each seed's mean eval_return over its last `late` metrics
    rows that hold one (late=1: the final evaluation; a seed with fewer rows averages all it has).
    Rows with a NaN return are skipped; a seed with none left scores NaN."""
    if late < 1:
        raise ValueError(f"late must be at least 1 (evaluations averaged per seed), got {late}")
    out = defaultdict(list)
    for key, returns, _ in _scored_rows(runs):
        out[key].append(returns[-late:].mean() if len(returns) else np.nan)
    return {k: np.array(v) for k, v in out.items()}


def final_steps(runs) -> dict:
    """(task, algorithm) -> array of each seed's env_steps at the last row its score uses (the
    budget it was scored at; NaN for a seed with no finite return), in final_returns' order."""
    out = defaultdict(list)
    for key, _, steps in _scored_rows(runs):
        out[key].append(steps[-1] if len(steps) else np.nan)
    return {k: np.array(v, dtype=float) for k, v in out.items()}


def _count(n: float) -> str:
    """An env-step count in three significant digits: 512, 4.04k, 49.2M, 1.5B."""
    n = float(f"{n:.3g}")  # round first, so 999,500 reads 1M rather than 1e+03k
    for scale, suffix in ((1e9, "B"), (1e6, "M"), (1e3, "k")):
        if abs(n) >= scale:
            return f"{n / scale:.3g}{suffix}"
    return f"{n:.3g}"


def _steps_text(steps) -> str:
    steps = steps[np.isfinite(steps)]
    if not len(steps):
        return "-"
    lo, hi = steps.min(), steps.max()
    return _count(hi) if lo == hi else f"{_count(lo)}-{_count(hi)}"


def unequal_budgets(budgets, tolerance: float = 0.05) -> list[str]:
    """Tasks whose seeds were scored at env steps more than `tolerance` apart (a run cut short,
    or different total_timesteps), each as 'task (algorithm steps, ...)': no equal budget."""
    out = []
    for task in sorted({t for t, _ in budgets}):
        reached = {a: b for (t, a), b in sorted(budgets.items())
                   if t == task and np.isfinite(b).any()}
        steps = np.concatenate([b[np.isfinite(b)] for b in reached.values()]) if reached else []
        if len(steps) and steps.min() < (1 - tolerance) * steps.max():
            out.append(f"{task} ({', '.join(f'{a} {_steps_text(b)}' for a, b in reached.items())})")
    return out


def bootstrap_ci(x, n_boot: int = N_BOOT, seed: int = RNG_SEED, alpha: float = 0.05):
    """Percentile bootstrap CI of the mean of x (resampling its values with replacement)."""
    x = np.asarray(x, dtype=float)
    idx = np.random.default_rng(seed).integers(0, len(x), size=(n_boot, len(x)))
    lo, hi = np.percentile(x[idx].mean(axis=1), [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def iqm(x, axis=None):
    """Interquartile mean: mean of the middle 50% (scipy.stats.trim_mean(x, 0.25))."""
    return stats.trim_mean(np.asarray(x, dtype=float), 0.25, axis=axis)


def stratified_bootstrap_iqm(scores_by_task, n_boot: int = N_BOOT, seed: int = RNG_SEED,
                             alpha: float = 0.05):
    """(IQM, lo, hi) of pooled scores; CI from resampling seeds within each task (rliable)."""
    groups = [np.asarray(v, dtype=float) for v in scores_by_task.values()]
    rng = np.random.default_rng(seed)
    boot = np.concatenate([g[rng.integers(0, len(g), size=(n_boot, len(g)))] for g in groups], 1)
    lo, hi = np.percentile(iqm(boot, axis=1), [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(iqm(np.concatenate(groups))), float(lo), float(hi)


def max_scores(runs, finals, overrides: dict | None = None) -> dict:
    """Task -> max score: --max-score, else 1000 for DM Control, else the best finite final
    return (NaN where no seed of the task has one)."""
    domains = {r["task"]: r["domain"] for r in runs}
    out = {}
    for task, domain in domains.items():
        scored = [v[np.isfinite(v)] for (t, _), v in finals.items() if t == task]
        best = max((float(v.max()) for v in scored if len(v)), default=np.nan)
        out[task] = DM_CONTROL_MAX if domain == "dm_control" else best
    out.update({k: float(v) for k, v in (overrides or {}).items() if k in out})
    return out


def write_report(runs, out_dir, max_score: dict | None = None, late: int = 1) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    finals = final_returns(runs, late)
    maxes = max_scores(runs, finals, max_score)
    domains = {r["task"]: r["domain"] for r in runs}
    what = "Final eval return" if late == 1 else f"Mean of each seed's last {late} eval returns"
    budgets = final_steps(runs)
    lines = ["# Run comparison", "", f"## {what} (mean and 95% bootstrap CI over seeds)",
             "", "| task | algorithm | mean | 95% CI | seeds | env steps |",
             "|---|---|---|---|---|---|"]
    unscored = []  # seeds with no finite return are left out of every statistic, and listed
    few = []  # groups with some but under FEW_SEEDS scored seeds, named in the report
    for (task, alg), v in sorted(finals.items()):
        ok = v[np.isfinite(v)]
        seeds = f"{len(ok)}" if len(ok) == len(v) else f"{len(ok)} of {len(v)}"
        if len(ok) < len(v):
            unscored.append(f"{task} / {alg} ({len(v) - len(ok)} of {len(v)})")
        if 0 < len(ok) < FEW_SEEDS:
            few.append(f"{task} / {alg} ({len(ok)})")
        steps = _steps_text(budgets[task, alg])
        if not len(ok):
            lines.append(f"| {task} | {alg} | - | - | {seeds} | {steps} |")
            continue
        lo, hi = bootstrap_ci(ok)
        lines.append(f"| {task} | {alg} | {ok.mean():.2f} | [{lo:.2f}, {hi:.2f}] | {seeds} "
                     f"| {steps} |")
    score = "final return" if late == 1 else f"mean of the last {late} eval returns"
    lines += ["", f"## IQM of max-normalised {score} per domain (stratified-bootstrap 95% CI)",
              "", "| domain | algorithm | IQM | 95% CI | tasks | scores |", "|---|---|---|---|---|---|"]
    by_group = defaultdict(dict)
    for (task, alg), v in finals.items():
        ok = v[np.isfinite(v)]
        if maxes[task] > 0 and len(ok):
            by_group[domains[task], alg][task] = ok / maxes[task]
    # An IQM compares algorithms only over the same tasks: in a domain where they cover
    # different tasks, each algorithm's IQM is taken over the tasks all of them have.
    iqm_notes = []
    for domain in sorted({d for d, _ in by_group}):
        groups = {alg: scores for (d, alg), scores in by_group.items() if d == domain}
        common = set.intersection(*(set(scores) for scores in groups.values()))
        extra = sorted({t for scores in groups.values() for t in scores} - common)
        if not extra:
            continue
        if not common:
            iqm_notes.append(f"{domain}: the algorithms share no task, so each IQM is over that "
                             "algorithm's own tasks and they are not comparable.")
            continue
        for alg, scores in groups.items():
            by_group[domain, alg] = {t: v for t, v in scores.items() if t in common}
        iqm_notes.append(f"{domain}: over the {len(common)} task(s) every algorithm has a score "
                         f"on; left out {', '.join(extra)}.")
    for (domain, alg), scores in sorted(by_group.items()):
        m, lo, hi = stratified_bootstrap_iqm(scores)
        n = sum(len(v) for v in scores.values())
        lines.append(f"| {domain} | {alg} | {m:.3f} | [{lo:.3f}, {hi:.3f}] | {len(scores)} | {n} |")
    if iqm_notes:
        lines += ["", "Tasks without a score for every algorithm of their domain are left out of "
                  "the IQM: " + " ".join(iqm_notes)]
    lines += ["", "## Max scores used for normalisation", "", "| task | domain | max score |",
              "|---|---|---|"]
    lines += [f"| {t} | {domains[t]} | {maxes[t]:g} |" for t in sorted(maxes)]
    skipped = sorted(t for t in maxes if not maxes[t] > 0)
    if skipped:
        lines += ["", f"Not normalised (max score <= 0 or none): {', '.join(skipped)}."]
    unequal = unequal_budgets(budgets)
    if unequal:
        lines += ["", "Scores taken at env steps more than 5% apart, so not at an equal budget: "
                  f"{'; '.join(unequal)}."]
    repeated = repeated_seeds(runs)
    if repeated:
        lines += ["", "Seeds found in more than one run directory, each counted once per run (right "
                  f"only for runs that differ on purpose, which then need --label): {'; '.join(repeated)}."]
    if few:
        which = "every task and algorithm" if len(few) == len(finals) else ", ".join(few)
        lines += ["", f"Fewer than {FEW_SEEDS} seeds ({which}): a bootstrap over seeds resamples "
                  "only the scores it has, so its intervals lie between them (with 1 seed they "
                  "have no width) and understate the uncertainty; run more seeds before reading "
                  "them as confidence intervals."]
    if unscored:
        lines += ["", "Seeds without a finite eval return in any row (no evaluation ended an episode), "
                  f"left out of every statistic: {', '.join(unscored)}."]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _curve(runs, task, alg):
    """Per env_steps value: mean wall time, mean return and its 95% CI across seeds."""
    points = defaultdict(lambda: ([], []))
    for run in runs:
        if (run["task"], run["algorithm"]) == (task, alg):
            m = run["metrics"]
            for s, w, r in zip(m["env_steps"], m["wall_time"], m["eval_return"]):
                if np.isnan(r):  # no episode ended in this row (pqn_atari.py): no point
                    continue
                points[s][0].append(w)
                points[s][1].append(r)
    steps = np.array(sorted(points))
    wall = np.array([np.mean(points[s][0]) for s in steps])
    mean = np.array([np.mean(points[s][1]) for s in steps])
    ci = np.array([bootstrap_ci(points[s][1], n_boot=1000) for s in steps]).reshape(-1, 2)
    return steps, wall, mean, ci


def plot_curves(runs, out_dir) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for task in sorted({r["task"] for r in runs}):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for alg in sorted({r["algorithm"] for r in runs if r["task"] == task}):
            steps, wall, mean, ci = _curve(runs, task, alg)
            for ax, x in zip(axes, (steps, wall)):
                (line,) = ax.plot(x, mean, label=alg)
                ax.fill_between(x, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)
        axes[0].set(xlabel="env steps", ylabel="eval return", title=task)
        axes[1].set(xlabel="wall-clock seconds", title=task)
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[0].legend()
        fig.tight_layout()
        path = out_dir / f"curves_{re.sub(r'[^A-Za-z0-9_.-]+', '_', task)}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def _pairs(items, what):
    out = {}
    for item in items or []:
        key, sep, value = item.rpartition("=")
        if not sep or not key:
            raise SystemExit(f"--{what} expects KEY=VALUE, got {item!r}")
        out[key] = value
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="run directories or folders above them")
    parser.add_argument("--out", required=True, help="report directory")
    parser.add_argument("--max-score", action="append", metavar="TASK=VALUE")
    parser.add_argument("--label", action="append", metavar="DIR=NAME")
    parser.add_argument("--late", type=int, default=1, metavar="K",
                        help="score each seed by the mean of its last K evaluations (default 1)")
    args = parser.parse_args(argv)
    if args.late < 1:
        raise SystemExit(f"--late must be at least 1 (the number of last evaluations averaged per "
                         f"seed), got {args.late}.")
    try:
        max_score = {k: float(v) for k, v in _pairs(args.max_score, "max-score").items()}
    except ValueError as e:
        raise SystemExit(f"--max-score value is not a number: {e}") from None
    runs = load_runs(args.runs, _pairs(args.label, "label"))
    if not runs:
        raise SystemExit("The metrics.csv files found hold no rows.")
    report = write_report(runs, args.out, max_score, args.late)
    pngs = plot_curves(runs, args.out)
    print(f"{len(runs)} run dir(s); wrote {report} and {len(pngs)} curve plot(s) in {args.out}")


if __name__ == "__main__":
    main()
