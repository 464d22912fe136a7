"""Every training script's train(seed) takes one integer seed: seed i of a vmapped run trains from
PRNGKey(seed + i). A PRNG key passed instead (as purejaxrl's train(rng) takes) would broadcast
into extra, duplicated seeds without any error, so it stops with one sentence."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

SCRIPTS = ["pqn_playground", "td3_playground", "pqn_minatar", "dqn_minatar", "ppo_minatar",
           "pqn_atari"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_seed_keys_take_one_integer_seed(script):
    seed_keys = importlib.import_module(f"purejaxql.{script}").seed_keys
    seed, n = int(np.random.default_rng().integers(1 << 20)), 3
    expected = np.stack([np.asarray(jax.random.PRNGKey(seed + i)) for i in range(n)])
    np.testing.assert_array_equal(np.asarray(seed_keys(seed, n)), expected)
    np.testing.assert_array_equal(np.asarray(jax.jit(seed_keys, static_argnums=1)(seed, n)),
                                  expected)
    for bad in (jax.random.PRNGKey(seed), jax.random.key(seed), jnp.arange(2), 1.0):
        for fn in (seed_keys, jax.jit(seed_keys, static_argnums=1)):
            with pytest.raises(TypeError, match=r"^train\(seed\) takes one integer seed, e\.g\. "
                                                r"train\(0\), but got a .+ value"):
                fn(bad, 1)
