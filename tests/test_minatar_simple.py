"""purejaxql/simplified/pqn_minatar_simple.py against purejaxql/pqn_minatar.py: same targets and
loss on the same batch and parameters, and it learns Breakout-MinAtar."""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compose
from test_pqn_minatar import LEARN, random_policy_return

from purejaxql import pqn_minatar as full
from purejaxql.simplified import pqn_minatar_simple as simple


def random_batch(rng, T=6, N=5, obs_shape=(10, 10, 4), A=3):
    term = rng.random((T, N)) < 0.15
    trunc = (rng.random((T, N)) < 0.15) & ~term
    term[-2:, 0], trunc[-2:, 1] = True, True  # episode ends on the last two steps, both kinds
    trunc[-2:, 0], term[-2:, 1] = False, False
    return dict(obs=rng.integers(0, 2, (T, N) + obs_shape).astype(np.float32),
                next_obs=rng.integers(0, 2, (T, N) + obs_shape).astype(np.float32),
                action=rng.integers(0, A, (T, N)), reward=rng.normal(size=(T, N)),
                terminated=term, truncated=trunc, episode_return=np.zeros((T, N)))


def test_minatar_simple_targets_and_loss_equal_the_full_script():
    rng = np.random.default_rng()
    b = {k: jnp.asarray(v) for k, v in random_batch(rng).items()}
    net, s_net = full.QNetwork(3, 8, 3, 32), simple.QNetwork(3, 8, 3, 32)
    params = net.init(jax.random.PRNGKey(int(rng.integers(1 << 30))), b["obs"][0, 0])
    # the same parameters drive both scripts' networks
    np.testing.assert_allclose(s_net.apply(params, b["obs"]), net.apply(params, b["obs"]),
                               rtol=1e-6)

    traj = full.Transition(**{k: b[k] for k in full.Transition._fields})
    for truncation in ("bootstrap", "terminal"):
        want = full.rollout_targets(lambda o: net.apply(params, o), traj, 0.99, 0.65, truncation)
        got = simple.rollout_targets(s_net, params, b, 0.99, 0.65, truncation)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # and the bare Q(lambda) recursion on arbitrary values
    value = jnp.asarray(rng.normal(size=b["reward"].shape))
    done = b["terminated"] | b["truncated"]
    np.testing.assert_allclose(
        simple.q_lambda_returns(b["reward"], value, b["terminated"], done, 0.9, 0.7),
        full.q_lambda_targets(b["reward"], value, b["terminated"], done, 0.9, 0.7),
        rtol=1e-5, atol=1e-5)

    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), b)
    target = jnp.asarray(rng.normal(size=flat["reward"].shape) * 3)
    want, _ = full.td_loss(net.apply(params, flat["obs"]), flat["action"], target)
    got = simple.td_loss(s_net, params, flat["obs"], flat["action"], target)
    np.testing.assert_allclose(got, want, rtol=1e-5)


@pytest.mark.slow
def test_minatar_simple_learns_breakout_far_better_than_random():
    random_return = random_policy_return()
    config = compose(config_name="pqn_minatar", overrides=LEARN)
    t = time.time()
    _, history = simple.train(config)
    learned = history[-1][1]
    print(f"random {random_return:.2f}, learned {learned:.2f} in {time.time() - t:.0f}s")
    assert random_return < 1.5
    # the full script's threshold (test_pqn_minatar): random 0.2-0.5 on Breakout
    assert learned > 4 * random_return + 2.0, (learned, random_return)
