"""Why MinAtar/Atari training is slow on CPU: XLA's CPU backend runs the gradient of a conv's
filter about 10x slower inside a loop body (lax.scan) than as a jitted call of its own
(jax-ml/jax#12868). Prints ms per step for the MinAtar network's conv (3x3 VALID, 4 -> 16
channels, a 128-sample minibatch of 10x10 frames): forward and filter gradient, alone and as 16
steps of a scan.

    python benchmarks/cpu_conv_in_loop.py [--batch 128] [--steps 16]
"""

import argparse
import time

import jax
import jax.numpy as jnp


def conv(w, x):
    return jax.lax.conv_general_dilated(x, w, (1, 1), "VALID",
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


def forward(w, x):
    return w + 1e-6 * conv(w, x).mean()


def filter_grad(w, x):
    return w - 1e-3 * jax.grad(lambda w: (conv(w, x) ** 2).sum())(w)


def ms_per_call(fn, *args, repeats):
    jax.block_until_ready(fn(*args))  # compile
    t = time.perf_counter()
    for _ in range(repeats):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / repeats * 1e3


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--steps", type=int, default=16)
    args = parser.parse_args()
    xs = jax.random.uniform(jax.random.PRNGKey(0), (args.steps, args.batch, 10, 10, 4))
    w = 0.01 * jax.random.normal(jax.random.PRNGKey(1), (3, 3, 4, 16))
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}, batch {args.batch}")
    print("| op | ms per step, one jitted call | ms per step, in a scan | ratio |")
    print("|---|---|---|---|")
    for name, op in (("forward", forward), ("filter gradient", filter_grad)):
        alone = ms_per_call(jax.jit(op), w, xs[0], repeats=100)
        scan = jax.jit(lambda w, xs, op=op: jax.lax.scan(lambda w, x: (op(w, x), None), w, xs)[0])
        looped = ms_per_call(scan, w, xs, repeats=10) / args.steps
        print(f"| {name} | {alone:.2f} | {looped:.2f} | {looped / alone:.1f} |")


if __name__ == "__main__":
    main()
