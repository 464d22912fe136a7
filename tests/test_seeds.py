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


def tiny_train(script):
    """`train` of `script`'s make_train with tiny settings (gymnax Pendulum for the Playground
    scripts, CartPole for pqn_atari's vector path)."""
    from conftest import compose
    from envs import GymnaxPendulum

    module = importlib.import_module(f"purejaxql.{script}")
    pendulum = GymnaxPendulum()
    if script == "pqn_playground":
        config = compose(overrides=["alg.num_envs=4", "alg.num_steps=4", "alg.num_minibatches=2",
                                    "alg.num_eval_envs=2", "alg.total_timesteps=64", "num_evals=1"])
        return module.make_train(config, env=pendulum, episode_length=pendulum.episode_length)
    if script == "td3_playground":
        from test_td3_playground import small

        config = small("alg.total_timesteps=64", "num_evals=1")
        return module.make_train(config, env=pendulum, episode_length=pendulum.episode_length)
    if script == "pqn_atari":
        return module.make_train(compose("pqn_atari", [
            "env=CartPole-v1", "alg.num_envs=4", "alg.num_steps=4", "alg.num_minibatches=2",
            "alg.mlp_hidden=[8]", "alg.total_timesteps=64", "num_logs=1"]))
    tiny = importlib.import_module(f"test_{script}").TINY  # the MinAtar scripts
    return module.make_train(compose(config_name=script, overrides=tiny + [
        "alg.total_timesteps=64", "num_evals=1"]))


@pytest.mark.parametrize("script", SCRIPTS)
def test_train_refuses_a_prng_key_and_traces_an_integer_seed(script):
    train = tiny_train(script)
    with pytest.raises(TypeError, match=r"^train\(seed\) takes one integer seed"):
        jax.eval_shape(train, jax.random.PRNGKey(0))
    _, metrics = jax.eval_shape(train, 0)
    # every metric is [log points, seeds]: one log point (the tiny budget) and one seed, not two
    assert {leaf.shape[:2] for leaf in jax.tree.leaves(metrics)} == {(1, 1)}
