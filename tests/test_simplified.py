"""The readable scripts in purejaxql/simplified/ against the full scripts: same targets and losses
on the same batch and parameters, and they learn."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compose
from envs import GymnaxPendulum

from purejaxql import pqn_playground as full
from purejaxql.simplified import pqn_playground_simple as simple


def random_batch(rng, T=6, N=5, D=3, A=2):
    term = rng.random((T, N)) < 0.15
    done = term | (rng.random((T, N)) < 0.15)
    done[-2:, :2] = True
    return dict(obs=rng.normal(size=(T, N, D)), next_obs=rng.normal(size=(T, N, D)),
                action=rng.uniform(-1, 1, size=(T, N, A)), det=rng.uniform(-1, 1, size=(T, N, A)),
                reward=rng.normal(size=(T, N)), terminated=term, done=done,
                fresh=rng.uniform(-1, 1, size=(T, N, A)))


def test_playground_simple_targets_and_losses_equal_the_full_script():
    rng = np.random.default_rng()
    b = {k: jnp.asarray(v) for k, v in random_batch(rng).items()}
    actor, critic = full.Actor((16, 16), 2), full.CriticEnsemble((32, 32), 2)
    s_actor, s_critic = simple.Actor((16, 16), 2), simple.CriticEnsemble((32, 32), 2)
    key = jax.random.PRNGKey(int(rng.integers(1 << 30)))
    ap = actor.init(key, b["obs"][0])
    cp = critic.init(key, b["obs"][0], b["action"][0])
    # the same parameters drive both scripts' networks
    np.testing.assert_allclose(s_actor.apply(ap, b["obs"]), actor.apply(ap, b["obs"]), rtol=1e-6)

    for bootstrap in ("greedy", "executed"):
        if bootstrap == "greedy":
            boot = actor.apply(ap, b["next_obs"])
        else:
            boot = full.executed_next_actions(b["action"], b["fresh"], b["done"])
        value = critic.apply(cp, b["next_obs"], boot).mean(0)
        for terminal in (b["terminated"], b["done"]):
            want = full.q_lambda_targets(b["reward"], value, terminal, b["done"], 0.99, 0.7)
            got = simple.q_lambda_returns(b["reward"], value, terminal, b["done"], 0.99, 0.7)
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)

    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), b)
    target = jnp.asarray(rng.normal(size=flat["reward"].shape) * 3)
    want, _ = full.critic_loss(critic, cp, flat["obs"], flat["action"], target)
    got = simple.critic_loss(s_critic, cp, {"actor": flat["obs"]}, flat["action"], target)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    want, _ = full.actor_loss(actor, critic, ap, cp, flat["obs"], flat["obs"], flat["det"], 10.0,
                              0.15, 1.0)
    got = simple.actor_loss(s_actor, s_critic, ap, cp, {"actor": flat["obs"]}, flat["det"], 10.0,
                            0.15, 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-5)


@pytest.mark.slow
def test_playground_simple_learns_pendulum():
    config = compose(overrides=[
        "alg.num_envs=64", "alg.num_steps=16", "alg.num_minibatches=8", "alg.num_epochs=4",
        "alg.actor_hidden=[64,64]", "alg.critic_hidden=[128,128]", "alg.num_eval_envs=32",
        "alg.lr_start=1e-3", "alg.lr_end=1e-4", "alg.gamma=0.95", "alg.normalize_reward=true",
        "alg.total_timesteps=150000", "num_evals=3"])
    env = GymnaxPendulum()
    *_, history = simple.train(config, env, env.episode_length)
    # random policy: about -1250 on this adapter (measured in test_pqn_playground)
    assert history[-1][1] > -600, history
    # the full script's schedule: num_evals evaluations, at the ends of its chunks
    sizes = full.schedule_sizes(config)
    assert [steps for steps, _ in history] == [
        (i + 1) * sizes["updates_per_chunk"] * sizes["batch"] for i in range(sizes["num_chunks"])]


def test_playground_simple_refuses_a_budget_below_one_update():
    config = compose(overrides=["alg.num_envs=64", "alg.num_steps=16", "alg.total_timesteps=500"])
    with pytest.raises(ValueError, match="smaller than one update"):
        simple.train(config, GymnaxPendulum(), GymnaxPendulum.episode_length)
