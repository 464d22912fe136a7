"""Measured comparison of the two target choices of pqn_playground.py:
  alg.bootstrap  = greedy   (V(s') = Q(s', pi(s')))  vs  executed  (V(s') = Q(s', a'_executed))
  alg.truncation = bootstrap (bootstrap through time limits from the true final obs)  vs  terminal
Each variant trains `--seeds` vmapped seeds through the script's chunk loop, prints every evaluation
as it arrives (and rewrites `--out` after each, so a run cut short keeps what it did), the final
eval return mean ± std per variant, and the per-seed mean of the last `--late` evaluations
(mean ± standard error over seeds; one evaluation is noisy, and a seed that dips at the very end
weighs less in the late mean), with its difference to the first variant's, paired by seed.

    python benchmarks/ablate_targets.py --env CartpoleSwingup --seeds 4 alg.total_timesteps=10000000
    python benchmarks/ablate_targets.py --pendulum --seeds 8      # CPU: gymnax Pendulum-v1 adapter
    python benchmarks/ablate_targets.py --variants greedy:terminal,executed:terminal ...  # a subset
                                        # (one process per variant runs them side by side)
    python benchmarks/ablate_targets.py --combine a.json b.json ...  # one table from such runs'
                                        # --out files (paired with the first file's first variant)
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from purejaxql import pqn_playground as pqn  # noqa: E402

VARIANTS = [("greedy", "bootstrap"), ("executed", "bootstrap"), ("greedy", "terminal"),
            ("executed", "terminal")]
PENDULUM = ["alg.num_envs=64", "alg.num_steps=16", "alg.num_minibatches=8",
            "alg.actor_hidden=[64,64]", "alg.critic_hidden=[128,128]", "alg.num_eval_envs=32",
            "alg.lr_start=1e-3", "alg.lr_end=1e-4", "alg.gamma=0.95", "alg.normalize_reward=true",
            "alg.total_timesteps=200000", "num_evals=4"]


def rounded(x):
    return [round(v, 1) for v in x.tolist()]


def mean_se(x):
    """Mean and standard error of the mean over seeds (nan for a single seed)."""
    se = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return float(x.mean()), float(se)


def write_json(path, rows):
    """Write atomically: a process killed mid-write leaves the previous file whole."""
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(rows, indent=2))
    os.replace(tmp, path)


def summarise(rows, late):
    """Fill each row's late mean (per seed: the mean of its last `late` evaluations, from its
    `history`) and its difference to the first row's, paired by seed: seed i starts from the same
    PRNG key in every variant, so the difference is taken seed by seed, and at the same
    evaluations (for a variant still training, the first one's history is cut to its length)."""
    first = np.asarray(rows[0]["history"], np.float64)  # [evaluations, seeds]
    for r in rows:
        history = np.asarray(r["history"], np.float64)
        if history.shape[1] != first.shape[1]:
            raise SystemExit(f"{r['bootstrap']}/{r['truncation']} has {history.shape[1]} seeds and "
                             f"the first variant {first.shape[1]}: paired differences need the "
                             "same seeds.")
        per_seed = history[-late:].mean(axis=0)
        late_mean, late_se = mean_se(per_seed)
        diff, diff_se = None, None
        if r is not rows[0]:
            n = min(len(history), len(first))
            diff, diff_se = mean_se(history[:n][-late:].mean(0) - first[:n][-late:].mean(0))
        r.update(late_evals=len(history[-late:]), late_mean=late_mean, late_se=late_se,
                 late_per_seed=rounded(per_seed), late_diff=diff, late_diff_se=diff_se)
    return rows


def print_table(rows):
    r0 = rows[0]
    print(f"\n{r0['task']}, {len(r0['per_seed'])} seeds, {r0['env_steps']:.3g} env steps, "
          f"device {r0['device']}")
    first = f"{r0['bootstrap']}/{r0['truncation']}"
    print(f"| bootstrap | truncation | final eval return (mean ± std) | mean of the last "
          f"{rows[-1]['late_evals']} evals (mean ± s.e.) | minus {first}'s, paired by seed "
          "(mean ± s.e.) |\n|---|---|---|---|---|")
    for r in rows:
        diff = "" if r["late_diff"] is None else f"{r['late_diff']:+.1f} ± {r['late_diff_se']:.1f}"
        print(f"| {r['bootstrap']} | {r['truncation']} | {r['mean']:.1f} ± {r['std']:.1f} | "
              f"{r['late_mean']:.1f} ± {r['late_se']:.1f} | {diff} |")


ROW_KEYS = ("bootstrap", "truncation", "task", "seed", "steps_per_eval", "env_steps", "device",
            "per_seed", "history")


def combine(paths, late, out):
    """One table from several runs' --out files (e.g. one process per variant, side by side)."""
    rows = []
    for path in paths:
        try:
            found = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise SystemExit(f"Cannot read {path} as an ablate_targets.py --out file ({e}).")
        for r in found:
            missing = [k for k in ROW_KEYS if k not in r]
            if missing:
                raise SystemExit(f"{path} lacks {missing}: it was written by an older "
                                 "ablate_targets.py; re-run that variant to combine it.")
        rows += found
    if not rows:
        raise SystemExit("The --combine files hold no variants.")
    names = [f"{r['bootstrap']}/{r['truncation']}" for r in rows]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SystemExit(f"{twice} appear more than once in the --combine files: give each "
                         "variant's file once.")
    for key in ("task", "seed", "steps_per_eval"):  # pairing and equal env steps need these equal
        values = sorted({str(r[key]) for r in rows})
        if len(values) > 1:
            raise SystemExit(f"The --combine files differ in {key} ({', '.join(values)}): only runs "
                             "of the same task, seed and evaluation spacing can be paired.")
    n = min(len(r["history"]) for r in rows)
    if any(len(r["history"]) != n for r in rows):  # a run cut short: compare at equal env steps
        for r in rows:
            r["history"] = r["history"][:n]
            final = np.asarray(r["history"][-1], np.float64)
            r.update(env_steps=r["steps_per_eval"] * n, mean=float(final.mean()),
                     std=float(final.std()), per_seed=rounded(final))
            r.pop("seconds", None)  # the whole run's time, no longer these evaluations'
        print(f"Not every variant finished: compared at the first {n} evaluations "
              f"({rows[0]['env_steps']:.3g} env steps), which every variant reached.")
    print_table(summarise(rows, late))
    if out:
        write_json(out, rows)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="CartpoleSwingup")
    p.add_argument("--pendulum", action="store_true")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--out", default=None)
    p.add_argument("--late", type=int, default=3, help="evaluations averaged for the late mean")
    p.add_argument("--variants", default=",".join(f"{b}:{t}" for b, t in VARIANTS),
                   help="comma-separated bootstrap:truncation pairs, e.g. greedy:terminal")
    p.add_argument("--combine", nargs="+", metavar="JSON",
                   help="print one table from earlier runs' --out files instead of training")
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    if args.late < 1:
        p.error("--late must be at least 1 (the number of last evaluations to average)")
    if args.combine:
        return combine(args.combine, args.late, args.out)
    variants = [tuple(v.split(":")) for v in args.variants.split(",")]
    unknown = [":".join(v) for v in variants if v not in VARIANTS]
    if unknown:
        p.error(f"unknown variant(s) {unknown}; choose from "
                f"{[':'.join(v) for v in VARIANTS]}")
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    env, episode_length = None, None
    base = [f"env={args.env}", f"num_seeds={args.seeds}"] + (PENDULUM if args.pendulum else [])
    if args.pendulum:
        sys.path.insert(0, str(ROOT / "tests"))
        from envs import GymnaxPendulum

        env = GymnaxPendulum()
        episode_length = env.episode_length
    rows = []
    task = "Pendulum-v1 (gymnax)" if args.pendulum else args.env
    for bootstrap, truncation in variants:
        with initialize_config_dir(config_dir=str(pqn.CONFIG_DIR), version_base="1.3"):
            cfg = compose("pqn_playground", overrides=base + args.overrides + [
                f"alg.bootstrap={bootstrap}", f"alg.truncation={truncation}"])
        config = OmegaConf.to_container(cfg, resolve=False)
        config.pop("hydra", None)
        config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
        jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
        t = time.time()
        # the script's own loop: one compiled chunk per evaluation, each printed as it arrives
        # (a run cut short still shows how far each variant got)
        trainer = pqn.make_trainer(config, env, episode_length)
        ts = jax.jit(trainer.init)(config["seed"])
        run_chunk = jax.jit(trainer.run_chunk, donate_argnums=0).lower(ts).compile()
        evals = []  # one array of per-seed eval returns per evaluation
        steps_per_eval = trainer.sizes["updates_per_chunk"] * trainer.sizes["batch"]
        rows.append(None)
        for chunk in range(trainer.sizes["num_chunks"]):
            ts, metrics = run_chunk(ts)
            evals.append(np.asarray(metrics["eval_return"], np.float64))
            steps = (chunk + 1) * steps_per_eval
            print(f"{bootstrap}/{truncation} {steps:.3g} env steps ({time.time() - t:.0f} s): "
                  f"eval return {rounded(evals[-1])}", flush=True)
            # the row so far, rewritten after every evaluation: a run cut short keeps its file
            rows[-1] = dict(bootstrap=bootstrap, truncation=truncation, task=task,
                            seed=config["seed"], steps_per_eval=steps_per_eval,
                            env_steps=steps, device=jax.devices()[0].device_kind,
                            mean=float(evals[-1].mean()), std=float(evals[-1].std()),
                            per_seed=rounded(evals[-1]), history=[e.tolist() for e in evals],
                            seconds=time.time() - t)
            summarise(rows, args.late)
            if args.out:
                write_json(args.out, rows)
        print(rows[-1], flush=True)
    print_table(rows)


if __name__ == "__main__":
    main()
