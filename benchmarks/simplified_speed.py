"""Training steps/s of each readable script (purejaxql/simplified/) against the full script it mirrors.

Both are launched the way users launch them (their Hydra CLIs), with the same config and budget.
Steps/s is measured between the first and the last progress point of a run, so compilation and the
first chunk are excluded from both: for the full scripts from metrics.csv (env_steps, wall_time),
for the simplified ones from the arrival times of their progress lines.

    python benchmarks/simplified_speed.py --out bench_simplified.json            # all three pairs
    python benchmarks/simplified_speed.py --pairs minatar --out /tmp/s.json
"""
import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# pair -> (full script, simplified script, shared overrides)
PAIRS = {
    "playground": ("purejaxql/pqn_playground.py", "purejaxql/simplified/pqn_playground_simple.py",
                   ["env=CartpoleSwingup", "env.impl=jax", "alg.total_timesteps=1310720", "num_evals=5"]),
    "minatar": ("purejaxql/pqn_minatar.py", "purejaxql/simplified/pqn_minatar_simple.py",
                ["env=Breakout-MinAtar", "alg.total_timesteps=2000000", "num_evals=5"]),
    "atari": ("purejaxql/pqn_atari.py", "purejaxql/simplified/pqn_atari_simple.py",
              ["env=Pong-v5", "alg.total_timesteps=1000000", "num_logs=5"]),
}
STEPS = re.compile(r"([\d,]+) env steps")


def launch(script: str, overrides: list[str], run_dir: Path, log: Path) -> list[tuple[float, str]]:
    """Run a script, returning its output lines with their arrival times."""
    cmd = [sys.executable, script, *overrides, f"hydra.run.dir={run_dir}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    lines = []
    with subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True) as proc, open(log, "w") as f:
        for line in proc.stdout:
            lines.append((time.time(), line.rstrip()))
            f.write(line)
    if proc.returncode:
        tail = "\n".join(l for _, l in lines[-5:])
        raise RuntimeError(f"{script} exited with {proc.returncode}:\n{tail}")
    return lines


def full_rate(run_dir: Path) -> float:
    rows = list(csv.DictReader(open(run_dir / "metrics.csv")))
    first, last = rows[0], rows[-1]
    seeds = len({r["seed"] for r in rows})
    steps = (float(last["env_steps"]) - float(first["env_steps"])) * seeds
    return steps / (float(last["wall_time"]) - float(first["wall_time"]))


def simple_rate(lines) -> float:
    points = [(t, int(m.group(1).replace(",", ""))) for t, l in lines if (m := STEPS.search(l))]
    (t0, s0), (t1, s1) = points[0], points[-1]
    return (s1 - s0) / (t1 - t0)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    parser.add_argument("--out", default="bench_simplified.json")
    parser.add_argument("--extra", nargs="*", default=[], help="overrides appended to every run")
    parser.add_argument("--logs", default=None, help="folder for the runs' logs (default: next to --out)")
    parser.add_argument("--keep", default=None,
                        help="keep the runs' directories (config, metrics.csv, summary) under "
                             "KEEP/<pair>_<full|simplified> instead of deleting them")
    args = parser.parse_args()
    logs = Path(args.logs or Path(args.out).parent / "simplified_logs")
    logs.mkdir(parents=True, exist_ok=True)
    import jax

    results = dict(device=jax.devices()[0].device_kind, backend=jax.default_backend(), pairs={})
    for name in args.pairs:
        full, simple, overrides = PAIRS[name]
        replaced = {e.split("=")[0] for e in args.extra}  # --extra wins over the pair's own keys
        overrides = [o for o in overrides if o.split("=")[0] not in replaced] + args.extra
        entry = dict(overrides=overrides)
        with tempfile.TemporaryDirectory() as tmp:
            for kind, script in (("full", full), ("simplified", simple)):
                run_dir = Path(args.keep or tmp) / (f"{name}_{kind}" if args.keep else kind)
                t = time.time()
                try:
                    lines = launch(script, overrides, run_dir, logs / f"{name}_{kind}.log")
                    rate = full_rate(run_dir) if kind == "full" else simple_rate(lines)
                    entry[kind] = dict(steps_per_s=rate, wall_s=time.time() - t)
                except Exception as e:  # report and go on with the other runs
                    entry[kind] = dict(error=str(e)[-600:])
                print(name, kind, entry[kind], flush=True)
        if "steps_per_s" in entry["full"] and "steps_per_s" in entry["simplified"]:
            entry["speedup"] = entry["full"]["steps_per_s"] / entry["simplified"]["steps_per_s"]
        results["pairs"][name] = entry
        Path(args.out).write_text(json.dumps(results, indent=2))

    print(f"\nTraining steps/s on {results['device']} (compilation excluded)")
    print(f"| pair | config | full | simplified | full / simplified |\n|---|---|---|---|---|")
    for name, e in results["pairs"].items():
        f, s = e["full"].get("steps_per_s"), e["simplified"].get("steps_per_s")
        fmt = lambda x: "failed" if x is None else f"{x:,.0f}"
        ratio = f"{e['speedup']:.1f}x" if "speedup" in e else "-"
        print(f"| {name} | {' '.join(e['overrides'])} | {fmt(f)} | {fmt(s)} | {ratio} |")


if __name__ == "__main__":
    main()
