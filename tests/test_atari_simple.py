"""purejaxql/simplified/pqn_atari_simple.py against purejaxql/pqn_atari.py: same targets and
(masked) loss on the same batch and parameters, for the CNN and the MLP torso, and a few
updates of its training loop on Pong and LunarLander run and give finite metrics (learning on
Atari is shown on the GPU, not here)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compose

from purejaxql import pqn_atari as full
from purejaxql.simplified import pqn_atari_simple as simple

pytest.importorskip("envpool")


def random_batch(rng, obs_shape, T=6, N=5, A=4):
    term = rng.random((T, N)) < 0.15
    trunc = (rng.random((T, N)) < 0.15) & ~term
    term[-2:, 0], trunc[-2:, 1] = True, True  # episode ends on the last two steps, both kinds
    trunc[-2:, 0], term[-2:, 1] = False, False
    if len(obs_shape) == 3:  # uint8 frames
        obs = lambda: rng.integers(0, 256, (T, N) + obs_shape).astype(np.uint8)  # noqa: E731
    else:
        obs = lambda: rng.normal(size=(T, N) + obs_shape).astype(np.float32)  # noqa: E731
    return dict(obs=obs(), next_obs=obs(), action=rng.integers(0, A, (T, N)),
                reward=rng.normal(size=(T, N)).astype(np.float32), terminated=term,
                done=term | trunc, valid=rng.random((T, N)) < 0.7)


@pytest.mark.parametrize("image", [True, False], ids=["cnn", "mlp"])
def test_atari_simple_targets_and_loss_equal_the_full_script(image):
    rng = np.random.default_rng()
    A, hidden = 4, (32, 16)
    b = {k: jnp.asarray(v) for k, v in random_batch(rng, (4, 84, 84) if image else (8,), A=A).items()}
    net, s_net = full.QNetwork(A, image, hidden), simple.QNetwork(A, image, hidden)
    params = net.init(jax.random.PRNGKey(int(rng.integers(1 << 30))), b["obs"][0, :1])
    assert ("NatureCNN_0" if image else "MLP_0") in params["params"]
    # the same parameters drive both scripts' networks
    np.testing.assert_allclose(s_net.apply(params, b["obs"]), net.apply(params, b["obs"]),
                               rtol=1e-6, atol=1e-6)

    want = full.q_lambda_targets(b["reward"], net.apply(params, b["next_obs"]),
                                 b["terminated"], b["done"], 0.99, 0.65)
    got = simple.rollout_targets(s_net, params, b["next_obs"], b["reward"], b["terminated"],
                                 b["done"], 0.99, 0.65)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # and the bare Q(lambda) recursion on arbitrary action values
    next_q = jnp.asarray(rng.normal(size=b["reward"].shape + (A,)))
    np.testing.assert_allclose(
        simple.q_lambda_returns(b["reward"], next_q, b["terminated"], b["done"], 0.9, 0.7),
        full.q_lambda_targets(b["reward"], next_q, b["terminated"], b["done"], 0.9, 0.7),
        rtol=1e-5, atol=1e-5)

    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), b)
    target = jnp.asarray(rng.normal(size=flat["reward"].shape) * 3)
    q_taken = jnp.take_along_axis(net.apply(params, flat["obs"]), flat["action"][:, None], -1)[:, 0]
    want = full.q_loss(q_taken, target, flat["valid"])
    got = simple.td_loss(s_net, params, flat["obs"], flat["action"], target, flat["valid"])
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert not np.isclose(got, full.q_loss(q_taken, target, jnp.ones_like(flat["valid"])))


TINY = ["alg.num_envs=4", "alg.num_steps=8", "alg.num_minibatches=2", "alg.num_epochs=1",
        "alg.mlp_hidden=[32,32]", "num_logs=2"]


@pytest.mark.parametrize("env, steps", [("Pong-v5", 256), ("LunarLander-v3", 1024)])
def test_atari_simple_few_updates_give_finite_metrics(env, steps):
    config = compose("pqn_atari", TINY + [f"env={env}", f"alg.total_timesteps={steps}"])
    params, history = simple.train(config)
    assert len(history) == 2 and history[-1]["env_steps"] == steps
    for row in history:
        for key in ("loss", "epsilon", "target_mean"):
            assert np.isfinite(row[key]), (key, row)
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(params))
    p = params["params"]
    if env == "Pong-v5":
        assert p["NatureCNN_0"]["Conv_0"]["kernel"].shape == (8, 8, 4, 32)
        assert p["Dense_0"]["kernel"].shape == (512, 6)
    else:
        assert p["MLP_0"]["Dense_0"]["kernel"].shape == (8, 32)
        assert sum(r["games"] for r in history) > 0  # random-ish landers crash within 1024 steps
        assert all(np.isfinite(r["score"]) for r in history if r["games"])


def test_atari_simple_refuses_the_ale_backend_in_one_sentence():
    config = compose("pqn_atari", ["env_backend=ale"])
    with pytest.raises(SystemExit, match="steps envpool only; env_backend=ale"):
        simple.make_env(config)
