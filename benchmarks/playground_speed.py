"""Speed of MuJoCo Playground tasks under pqn_playground.py, on whatever device JAX sees.

Prints two tables (and writes them as JSON with --out):
  1. raw env stepping: steps/s of `lax.scan` over vmapped env.step, for each task x physics
     backend (impl jax / warp), at the preset's num_envs, the env built as pqn_playground.py
     builds it (`load_playground`: Playground's config, and for warp its solver-overflow
     printing off). Actions (--actions): `uniform` on [-1, 1] (the tables in the README up
     to 2026-12-21), or `noise`, clip(N(0, 1), -1, 1), the DM Control preset's exploration noise at
     its start (sigma_start 1) around a zero action: a third of them at the bounds;
  2. end-to-end training: env steps/s of pqn_playground's jitted train for a few updates with
     the DM Control preset (rollout + targets + 4x32 minibatch updates + one evaluation).
Compilation is excluded from both (timed separately).

    python benchmarks/playground_speed.py --tasks CheetahRun WalkerRun CartpoleSwingup \
        --impls jax warp --e2e-impl warp --out bench.json
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from purejaxql import pqn_playground as pqn  # noqa: E402


def random_actions(kind, key, shape):
    if kind == "uniform":
        return jax.random.uniform(key, shape, minval=-1, maxval=1)
    if kind == "noise":
        return jnp.clip(jax.random.normal(key, shape), -1, 1)
    raise ValueError(f"--actions must be 'uniform' or 'noise', got {kind!r}")


def raw_stepping(task, impl, num_envs, steps, actions="uniform"):
    if impl == "warp":
        import warp  # noqa: F401  (missing: an error row, not load_playground's fallback to jax)
    env_cfg = dict(name=task, impl=impl, overrides={}, randomize=False, menagerie_path=None)
    env = pqn.load_playground(env_cfg, pqn.playground_domains()[task])[0]

    def rollout(state, rng):
        def step(s, k):
            a = random_actions(actions, k, (num_envs, env.action_size))
            return jax.vmap(env.step)(s, a), None

        return jax.lax.scan(step, state, jax.random.split(rng, steps))[0]

    t = time.time()
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    fn = jax.jit(rollout).lower(state, jax.random.PRNGKey(1)).compile()
    compile_s = time.time() - t
    jax.block_until_ready(fn(state, jax.random.PRNGKey(1)))  # warm-up
    t = time.time()
    jax.block_until_ready(fn(state, jax.random.PRNGKey(2)))
    dt = time.time() - t
    return dict(task=task, impl=impl, actions=actions, num_envs=num_envs,
                steps_per_s=num_envs * steps / dt,
                ms_per_step=1e3 * dt / steps, compile_s=compile_s)


def end_to_end(task, impl, updates, num_seeds, precision, overrides=()):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(pqn.CONFIG_DIR), version_base="1.3"):
        cfg = compose("pqn_playground", overrides=[f"env={task}", f"env.impl={impl}",
                                                   f"num_seeds={num_seeds}", "num_evals=1", *overrides])
    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("hydra", None)
    alg = config["alg"]
    alg["total_timesteps"] = updates * alg["num_envs"] * alg["num_steps"]
    with jax.default_matmul_precision(precision):
        t = time.time()
        train = jax.jit(pqn.make_train(config)).lower(0).compile()
        compile_s = time.time() - t
        t = time.time()
        _, metrics = jax.block_until_ready(train(0))
        dt = time.time() - t
    return dict(task=task, impl=impl, num_envs=alg["num_envs"], num_seeds=num_seeds,
                updates=updates, precision=precision,
                steps_per_s=alg["total_timesteps"] * num_seeds / dt, seconds=dt,
                compile_s=compile_s, finite=bool(jnp.isfinite(metrics["critic_loss"]).all()))


def table(rows, cols):
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(
            f"{r[c]:,.0f}" if isinstance(r[c], float) and abs(r[c]) >= 100 else
            f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", nargs="+", default=["CheetahRun", "WalkerRun", "CartpoleSwingup"])
    p.add_argument("--impls", nargs="+", default=["jax", "warp"])
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--actions", nargs="+", default=["uniform"], choices=["uniform", "noise"],
                   help="raw stepping's action distributions (each one a row per task and impl)")
    p.add_argument("--e2e-impl", nargs="*", default=["auto"], help="impls, or 'auto'")
    p.add_argument("--e2e-updates", type=int, default=20)
    p.add_argument("--e2e-seeds", type=int, default=1)
    p.add_argument("--precision", default="highest")
    p.add_argument("--e2e-overrides", nargs="*", default=[], help="extra Hydra overrides")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    device = jax.devices()[0].device_kind
    print(f"device: {device}, jax {jax.__version__}", flush=True)
    raw, e2e = [], []
    for task in args.tasks:
        for impl in args.impls:
            for actions in args.actions:
                try:
                    raw.append(raw_stepping(task, impl, args.num_envs, args.steps, actions))
                except Exception as e:  # report and go on: one failing backend must not hide the rest
                    raw.append(dict(task=task, impl=impl, actions=actions, num_envs=args.num_envs,
                                    steps_per_s=float("nan"), ms_per_step=float("nan"),
                                    compile_s=float("nan"), error=repr(e)[:300]))
                print(raw[-1], flush=True)
    if args.e2e_impl == ["auto"]:  # the backend that stepped the first task faster
        first = [r for r in raw if r["task"] == args.tasks[0] and r["actions"] == args.actions[0]
                 and r["steps_per_s"] == r["steps_per_s"]]
        args.e2e_impl = [max(first, key=lambda r: r["steps_per_s"])["impl"]]
        print(f"end-to-end runs use impl={args.e2e_impl[0]}", flush=True)
    for task in args.tasks if args.e2e_updates > 0 else []:
        for impl in args.e2e_impl:
            e2e.append(end_to_end(task, impl, args.e2e_updates, args.e2e_seeds, args.precision,
                                  args.e2e_overrides))
            print(e2e[-1], flush=True)
    print(f"\nRaw env stepping, {args.num_envs} envs, random actions ({device})")
    print(table(raw, ["task", "impl", "actions", "steps_per_s", "ms_per_step", "compile_s"]))
    if e2e:
        print(f"\nEnd-to-end PQN training, DM Control preset ({device})")
        print(table(e2e, ["task", "impl", "num_seeds", "updates", "steps_per_s", "compile_s"]))
    if args.out:
        Path(args.out).write_text(json.dumps(dict(device=device, jax=jax.__version__, raw=raw,
                                                  e2e=e2e, e2e_impl=args.e2e_impl), indent=2))


if __name__ == "__main__":
    main()
