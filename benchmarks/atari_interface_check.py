"""Does pqn_atari.py's jitted env step return what the envs return? For each env interface
(envpool's XLA step, envpool's Python step in an io_callback, ale-py's vector env in the
callback), steps a pool inside one jitted `lax.scan` with random actions and, on a second pool
with the same env seeds, the same actions from plain Python, then compares every output step by
step. Also counts the steps whose clipped and raw rewards differ in sign (never, for correct data)
and the mean raw score of the games that ended. (env_interface=host, the GPU default, needs no
check: it is the plain Python step itself, with the policy and update jitted around it.) Run it
first on a new machine or jax version:

    python benchmarks/atari_interface_check.py [--game Pong] [--envs 128] [--steps 3000] [--threads 16]
"""

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from purejaxql import pqn_atari as P  # noqa: E402

NAMES = ("obs (checksums)", "reward", "terminated", "truncated", "raw reward", "game over")


def config_for(game, envs, threads, interface, backend):
    """The script's config, composed as its command line would be, as a plain dict."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    overrides = [f"env={game}-v5", f"alg.num_envs={envs}", f"env_threads={threads}",
                 f"env_interface={interface}", f"env_backend={backend}"]
    with initialize_config_dir(str(P.CONFIG_DIR), version_base="1.3"):
        config = OmegaConf.to_container(compose("pqn_atari", overrides), resolve=False)
    config.pop("hydra", None)
    return config


def checksums(obs, xp):
    """Two checksums of each env's observation (the frames themselves would take gigabytes): the
    sum of its pixels and a position-weighted sum, which also catches moved pixels."""
    flat = obs.reshape(obs.shape[0], -1).astype(xp.int64 if xp is np else xp.int32)
    weights = (xp.arange(flat.shape[1]) % 127 + 1).astype(flat.dtype)
    return xp.stack([flat.sum(1), (flat * weights).sum(1)], axis=1)


def host_reference(config, info, actions):
    """The same steps from plain Python on a fresh pool with the same env seeds."""
    env = P.make_pool(config, info)
    env.reset()
    outs = []
    for a in actions:
        obs, reward, term, trunc, out = env.step(a)
        outs.append((checksums(np.asarray(obs), np), np.array(reward, np.float32),
                     np.array(term, bool), np.array(trunc, bool),
                     np.array(out.get("reward", reward), np.float32),
                     np.array(out.get("terminated", term), bool)))
    return [np.stack(x) for x in zip(*outs)]


def jitted(config, info, actions):
    env = P.make_pool(config, info)
    handle, step = P.make_env_step(env, config, info)
    env.reset()

    def body(h, acts):
        h, (obs, *rest) = step(h, acts)
        return h, (checksums(obs, jnp), *rest)
    roll = jax.jit(lambda h, acts: jax.lax.scan(body, h, acts)[1])
    return [np.asarray(x).astype(np.int64) if i == 0 else np.asarray(x)
            for i, x in enumerate(roll(jnp.asarray(handle), jnp.asarray(actions)))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--game", default="Pong")
    parser.add_argument("--envs", type=int, default=128)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--threads", type=int, default=8)
    parser.add_argument("--interfaces", nargs="+", default=["xla", "callback", "ale"],
                        help="xla, callback (both envpool) and ale (ale-py through the callback)")
    args = parser.parse_args()
    print(f"{args.game}-v5, {args.envs} envs x {args.steps} steps of random actions, "
          f"jax {jax.__version__} on {jax.devices()[0].device_kind}\n")
    print("| interface | outputs equal to plain Python's | sign(reward) != sign(raw) steps "
          "| games | mean raw score |")
    print("|---|---|---|---|---|")
    for name in args.interfaces:
        interface, backend = ("callback", "ale") if name == "ale" else (name, "envpool")
        try:
            config = config_for(args.game, args.envs, args.threads, interface, backend)
            info = P.env_info(config)
        except (SystemExit, ValueError, ImportError) as e:
            print(f"| {name} | not available here: {e} | | | |")
            continue
        rng = np.random.default_rng(0)
        actions = rng.integers(0, info.num_actions, (args.steps, args.envs)).astype(np.int32)
        ref, got = host_reference(config, info, actions), jitted(config, info, actions)
        differ = [n for n, a, b in zip(NAMES, ref, got) if not np.array_equal(a, b)]
        _, reward, _, trunc, raw, game_end = got
        over = game_end | trunc
        scores, score = [], np.zeros(args.envs)
        for t in range(args.steps):  # each env's raw score, summed over its finished games
            score += raw[t]
            scores += list(score[over[t]])
            score[over[t]] = 0.0
        mean = f"{np.mean(scores):.2f}" if scores else "no game ended"
        print(f"| {name} | {'yes' if not differ else 'no: ' + ', '.join(differ)} "
              f"| {int((np.sign(reward) != np.sign(raw)).sum())} | {len(scores)} | {mean} |")


if __name__ == "__main__":
    main()
