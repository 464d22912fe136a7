"""Measured comparison of the two target choices of pqn_playground.py:
  alg.bootstrap  = greedy   (V(s') = Q(s', pi(s')))  vs  executed  (V(s') = Q(s', a'_executed))
  alg.truncation = bootstrap (bootstrap through time limits from the true final obs)  vs  terminal
Each variant trains `--seeds` vmapped seeds through the script's chunk loop, prints every evaluation
as it arrives, the final eval return mean ± std per variant, and the per-seed mean of the last
`--late` evaluations (mean ± standard error over seeds; one evaluation is noisy, and a seed that
dips at the very end weighs less in the late mean), with its difference to the first variant's,
paired by seed.

    python benchmarks/ablate_targets.py --env CartpoleSwingup --seeds 4 alg.total_timesteps=10000000
    python benchmarks/ablate_targets.py --pendulum --seeds 8      # CPU: gymnax Pendulum-v1 adapter
    python benchmarks/ablate_targets.py --variants greedy:terminal,executed:terminal ...  # a subset
                                        # (one process per variant runs them side by side)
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


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="CartpoleSwingup")
    p.add_argument("--pendulum", action="store_true")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--out", default=None)
    p.add_argument("--late", type=int, default=3, help="evaluations averaged for the late mean")
    p.add_argument("--variants", default=",".join(f"{b}:{t}" for b, t in VARIANTS),
                   help="comma-separated bootstrap:truncation pairs, e.g. greedy:terminal")
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    if args.late < 1:
        p.error("--late must be at least 1 (the number of last evaluations to average)")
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
    rows, lates = [], []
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
        for chunk in range(trainer.sizes["num_chunks"]):
            ts, metrics = run_chunk(ts)
            evals.append(np.asarray(metrics["eval_return"], np.float64))
            steps = (chunk + 1) * trainer.sizes["updates_per_chunk"] * trainer.sizes["batch"]
            print(f"{bootstrap}/{truncation} {steps:.3g} env steps ({time.time() - t:.0f} s): "
                  f"eval return {rounded(evals[-1])}", flush=True)
        final, late = evals[-1], np.mean(evals[-args.late:], axis=0)  # late: per seed
        lates.append(late)
        # seeds are paired across variants (seed i starts from the same PRNG key in each), so
        # the difference to the first variant is taken seed by seed
        diff, diff_se = mean_se(late - lates[0]) if len(lates) > 1 else (None, None)
        late_mean, late_se = mean_se(late)
        rows.append(dict(bootstrap=bootstrap, truncation=truncation, mean=float(final.mean()),
                         std=float(final.std()), per_seed=rounded(final),
                         late_evals=len(evals[-args.late:]), late_mean=late_mean,
                         late_se=late_se, late_per_seed=rounded(late),
                         late_diff=diff, late_diff_se=diff_se,
                         history=[rounded(e) for e in evals], seconds=time.time() - t))
        print(rows[-1], flush=True)
    task = "Pendulum-v1 (gymnax)" if args.pendulum else args.env
    print(f"\n{task}, {args.seeds} seeds, {config['alg']['total_timesteps']:.3g} env steps, "
          f"device {jax.devices()[0].device_kind}")
    first = "/".join(variants[0])
    print(f"| bootstrap | truncation | final eval return (mean ± std) | mean of the last "
          f"{rows[-1]['late_evals']} evals (mean ± s.e.) | minus {first}'s, paired by seed "
          "(mean ± s.e.) |\n|---|---|---|---|---|")
    for r in rows:
        diff = "" if r["late_diff"] is None else f"{r['late_diff']:+.1f} ± {r['late_diff_se']:.1f}"
        print(f"| {r['bootstrap']} | {r['truncation']} | {r['mean']:.1f} ± {r['std']:.1f} | "
              f"{r['late_mean']:.1f} ± {r['late_se']:.1f} | {diff} |")
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
