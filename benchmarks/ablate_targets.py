"""Measured comparison of the two target choices of pqn_playground.py:
  alg.bootstrap  = greedy   (V(s') = Q(s', pi(s')))  vs  executed  (V(s') = Q(s', a'_executed))
  alg.truncation = bootstrap (bootstrap through time limits from the true final obs)  vs  terminal
Each variant trains `--seeds` vmapped seeds through the script's chunk loop, prints every evaluation
as it arrives (and rewrites `--out` after each, so a run cut short keeps what it did), the final
eval return mean ± std per variant, and the per-seed mean of the last `--late` evaluations (mean ± standard error over seeds; one evaluation is noisy, and a seed that
dips at the very end weighs less in the late mean), with its difference to the first variant's,
paired by seed.

    python benchmarks/ablate_targets.py --env CartpoleSwingup --seeds 4 alg.total_timesteps=10000000
    python benchmarks/ablate_targets.py --pendulum --seeds 8      # CPU: gymnax Pendulum-v1 adapter
    python benchmarks/ablate_targets.py --variants greedy:terminal,executed:terminal ...  # a subset
                                        # (one process per variant runs them side by side)
    python benchmarks/ablate_targets.py --combine a.json b.json ...  # one table from such runs'
                                        # --out files (paired with the first file's first variant)
"""

import argparse
import json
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


def summarise(rows, late):
    """Fill each row's late mean (per seed: the mean of its last `late` evaluations, from its
    `history`) and its difference to the first row's, paired by seed: seed i starts from the same
    PRNG key in every variant, so the difference is taken seed by seed."""
    first = None
    for r in rows:
        evals = np.asarray(r["history"], np.float64)[-late:]  # [evaluations, seeds]
        per_seed = evals.mean(axis=0)
        first = per_seed if first is None else first
        if len(per_seed) != len(first):
            raise SystemExit(f"{r['bootstrap']}/{r['truncation']} has {len(per_seed)} seeds and the "
                             f"first variant {len(first)}: paired differences need the same seeds.")
        late_mean, late_se = mean_se(per_seed)
        diff, diff_se = mean_se(per_seed - first) if r is not rows[0] else (None, None)
        r.update(late_evals=len(evals), late_mean=late_mean, late_se=late_se,
                 late_per_seed=rounded(per_seed), late_diff=diff, late_diff_se=diff_se)
    return rows


def print_table(rows):
    r0 = rows[0]
    print(f"\n{r0.get('task')}, {len(r0['per_seed'])} seeds, {r0.get('env_steps', float('nan')):.3g} "
          f"env steps, device {r0.get('device')}")
    first = f"{r0['bootstrap']}/{r0['truncation']}"
    print(f"| bootstrap | truncation | final eval return (mean ± std) | mean of the last "
          f"{rows[-1]['late_evals']} evals (mean ± s.e.) | minus {first}'s, paired by seed "
          "(mean ± s.e.) |\n|---|---|---|---|---|")
    for r in rows:
        diff = "" if r["late_diff"] is None else f"{r['late_diff']:+.1f} ± {r['late_diff_se']:.1f}"
        print(f"| {r['bootstrap']} | {r['truncation']} | {r['mean']:.1f} ± {r['std']:.1f} | "
              f"{r['late_mean']:.1f} ± {r['late_se']:.1f} | {diff} |")


def combine(paths, late, out):
    """One table from several runs' --out files (e.g. one process per variant, side by side)."""
    rows = [r for path in paths for r in json.loads(Path(path).read_text())]
    if not rows:
        raise SystemExit("The --combine files hold no variants.")
    n = min(len(r["history"]) for r in rows)
    if any(len(r["history"]) != n for r in rows):  # a run cut short: compare at equal env steps
        for r in rows:
            steps_per_eval = r["env_steps"] / len(r["history"])
            r["history"] = r["history"][:n]
            final = np.asarray(r["history"][-1], np.float64)
            r.update(env_steps=int(steps_per_eval * n), mean=float(final.mean()),
                     std=float(final.std()), per_seed=rounded(final))
        print(f"Not every variant finished: compared at the first {n} evaluations "
              f"({rows[0]['env_steps']:.3g} env steps), which every variant reached.")
    print_table(summarise(rows, late))
    if out:
        Path(out).write_text(json.dumps(rows, indent=2))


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
        rows.append(None)
        for chunk in range(trainer.sizes["num_chunks"]):
            ts, metrics = run_chunk(ts)
            evals.append(np.asarray(metrics["eval_return"], np.float64))
            steps = (chunk + 1) * trainer.sizes["updates_per_chunk"] * trainer.sizes["batch"]
            print(f"{bootstrap}/{truncation} {steps:.3g} env steps ({time.time() - t:.0f} s): "
                  f"eval return {rounded(evals[-1])}", flush=True)
            # the row so far, rewritten after every evaluation: a run cut short keeps its file
            rows[-1] = dict(bootstrap=bootstrap, truncation=truncation, task=task,
                            env_steps=steps, device=jax.devices()[0].device_kind,
                            mean=float(evals[-1].mean()), std=float(evals[-1].std()),
                            per_seed=rounded(evals[-1]), history=[e.tolist() for e in evals],
                            seconds=time.time() - t)
            summarise(rows, args.late)
            if args.out:
                Path(args.out).write_text(json.dumps(rows, indent=2))
        print(rows[-1], flush=True)
    print_table(rows)


if __name__ == "__main__":
    main()
