"""Raw Atari stepping speed of pqn_atari.py's two env backends: envpool and ale-py's vector env
(through the script's ALEVectorEnv, as env_backend=ale trains), random actions, host-side
(no JAX), all cores unless --threads is given. Prints a markdown table.

    python benchmarks/atari_backends.py [--game Pong] [--envs 8 32 128] [--steps 300]
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from purejaxql.pqn_atari import ALEVectorEnv, ale_names  # noqa: E402

SETTINGS = dict(episodic_life=True, reward_clip=True)  # the preset's


def make(backend, game, n, threads):
    if backend == "ale":
        return ALEVectorEnv(ale_names()[f"{game}-v5"], list(range(n)), threads, **SETTINGS)
    import envpool

    return envpool.make(f"{game}-v5", env_type="gymnasium", num_envs=n, batch_size=n,
                        num_threads=threads, **SETTINGS)


def steps_per_second(env, n, actions, steps):
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):  # warm-up
        env.step(rng.integers(0, actions, n).astype(np.int32))
    t = time.perf_counter()
    for _ in range(steps):
        env.step(rng.integers(0, actions, n).astype(np.int32))
    return steps * n / (time.perf_counter() - t)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--game", default="Pong")
    parser.add_argument("--envs", type=int, nargs="+", default=[8, 32, 128])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    print(f"{args.game}-v5, {os.cpu_count()} cores, threads={args.threads or 'all'}, "
          f"{args.steps} steps of random actions\n")
    print("| envs | envpool steps/s | ale-py steps/s |")
    print("| ---: | ---: | ---: |")
    for n in args.envs:
        rates = []
        for backend in ("envpool", "ale"):
            env = make(backend, args.game, n, args.threads)
            space = env.env.single_action_space if backend == "ale" else env.action_space
            rates.append(steps_per_second(env, n, space.n, args.steps))
            env.close()
        print(f"| {n} | {rates[0]:,.0f} | {rates[1]:,.0f} |")


if __name__ == "__main__":
    main()
