"""Tests of purejaxql/pqn_minatar.py: pieces against slow NumPy references, the environment
wrapper, config and error handling, and learning Breakout-MinAtar end to end."""

import json
import subprocess
import sys

import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, compose
from references import random_episode_ends, reference_targets
from flax import struct
from gymnax.environments import spaces

from purejaxql import pqn_minatar as pqn

TINY = ["alg.num_envs=8", "alg.num_steps=4", "alg.num_minibatches=2", "alg.num_epochs=1",
        "alg.conv_filters=4", "alg.hidden=16", "alg.num_eval_envs=4"]


def config_of(*overrides):
    config = compose(config_name="pqn_minatar", overrides=TINY + list(overrides))
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


# ---------------------------------------------------------------------------------------------
# Small gymnax-style test environments (reset_env / step_env, image observations)
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class CounterState:
    t: jax.Array
    uid: jax.Array
    time: jax.Array


@struct.dataclass
class CounterParams:
    max_steps_in_episode: int = 5


class CounterEnv:
    """Deterministic: obs is a 5x5x2 image filled with [t, uid]; reward = t + action; terminates
    when t reaches `terminate_at` (never if 0). `six` returns gymnax's 6-tuple step signature;
    `nan_from` turns the reward NaN from that episode step on."""

    def __init__(self, terminate_at=0, six=False, nan_from=0):
        self.terminate_at, self.six, self.nan_from = terminate_at, six, nan_from

    def _obs(self, s):
        return jnp.broadcast_to(jnp.stack([s.t, s.uid]), (5, 5, 2))

    def reset_env(self, key, params):
        s = CounterState(jnp.asarray(0.0), jax.random.uniform(key), jnp.asarray(0))
        return self._obs(s), s

    def step_env(self, key, state, action, params):
        s = CounterState(state.t + 1.0, state.uid, state.time + 1)
        terminated = (s.t == self.terminate_at) if self.terminate_at else jnp.asarray(False)
        reward = s.t + action
        if self.nan_from:
            reward = jnp.where(s.t >= self.nan_from, jnp.nan, reward)
        if self.six:
            return self._obs(s), s, reward, terminated, jnp.asarray(False), {}
        return self._obs(s), s, reward, terminated, {}

    def action_space(self, params):
        return spaces.Discrete(2)

    def observation_space(self, params):
        return spaces.Box(0.0, 1e3, (5, 5, 2))


# ---------------------------------------------------------------------------------------------
# Q(lambda) targets against a NumPy loop
# ---------------------------------------------------------------------------------------------


def test_q_lambda_targets_match_numpy_reference():
    rng = np.random.default_rng()
    T, N, gamma, lam = 9, 12, 0.97, 0.65
    for _ in range(3):
        rewards, values = rng.normal(size=(T, N)), rng.normal(size=(T, N))
        term, trunc = random_episode_ends(rng, T, N)
        done = term | trunc
        got = pqn.q_lambda_targets(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(term),
                                   jnp.asarray(done), gamma, lam)
        np.testing.assert_allclose(got, reference_targets(rewards, values, term, done, gamma, lam),
                                   rtol=1e-5, atol=1e-5)


def test_target_two_before_the_end_uses_the_value_of_its_own_next_state():
    rewards, values = jnp.zeros((2, 1)), jnp.array([[1.0], [100.0]])
    no = jnp.zeros((2, 1), bool)
    g = pqn.q_lambda_targets(rewards, values, no, no, 1.0, 0.5)
    assert float(g[1, 0]) == pytest.approx(100.0)
    assert float(g[0, 0]) == pytest.approx(0.5 * 1.0 + 0.5 * 100.0)


@pytest.mark.parametrize("truncation", ["bootstrap", "terminal"])
def test_rollout_targets_bootstrap_from_max_q_of_the_true_next_obs(truncation):
    """Full target pipeline with a random linear Q-function against a per-step loop. Where an
    episode ended, next_obs (the true final obs) differs from obs[t+1] (a reset obs); the
    reference only ever looks at next_obs."""
    rng = np.random.default_rng()
    T, N, D, A, gamma, lam = 8, 7, 5, 3, 0.99, 0.65
    W = rng.normal(size=(A, D))
    obs, next_obs = rng.normal(size=(T, N, D)), rng.normal(size=(T, N, D))
    rewards = rng.normal(size=(T, N))
    term, trunc = random_episode_ends(rng, T, N)
    done = term | trunc
    values = np.zeros((T, N))
    for t in range(T):
        for n in range(N):
            values[t, n] = max(W[a] @ next_obs[t, n] for a in range(A))
    terminal = done if truncation == "terminal" else term
    expected = reference_targets(rewards, values, terminal, done, gamma, lam)

    traj = pqn.Transition(jnp.asarray(obs), jnp.zeros((T, N), jnp.int32), jnp.asarray(rewards),
                          jnp.asarray(next_obs), jnp.asarray(term), jnp.asarray(trunc),
                          jnp.zeros((T, N)))
    got = pqn.rollout_targets(lambda x: x @ jnp.asarray(W).T, traj, gamma, lam, truncation)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Loss, epsilon schedule, epsilon-greedy
# ---------------------------------------------------------------------------------------------


def test_td_loss_matches_formula():
    rng = np.random.default_rng()
    q, a, g = rng.normal(size=(40, 4)), rng.integers(0, 4, size=40), rng.normal(size=40)
    expected = np.mean([0.5 * (q[i, a[i]] - g[i]) ** 2 for i in range(40)])
    loss, chosen = pqn.td_loss(jnp.asarray(q), jnp.asarray(a), jnp.asarray(g))
    assert float(loss) == pytest.approx(expected, rel=1e-5)
    np.testing.assert_allclose(chosen, q[np.arange(40), a], rtol=1e-6)


def test_epsilon_decays_linearly_then_stays():
    start, end, frac = 1.0, 0.05, 0.1
    for p in np.linspace(0, 1, 21):
        expected = start + (end - start) * min(p / frac, 1.0)
        assert float(pqn.epsilon(p, start, end, frac)) == pytest.approx(expected, abs=1e-6)
    assert float(pqn.epsilon(0.05, start, end, frac)) == pytest.approx(0.525, abs=1e-6)


def test_eps_greedy_explores_at_the_given_rate():
    rng = np.random.default_rng()
    n, A = 20000, 4
    q = jnp.asarray(rng.normal(size=(n, A)))
    greedy = np.argmax(np.asarray(q), -1)
    key = jax.random.PRNGKey(int(rng.integers(1 << 30)))
    np.testing.assert_array_equal(pqn.eps_greedy(key, q, 0.0), greedy)
    for eps in (0.3, 1.0):
        actions = np.asarray(pqn.eps_greedy(key, q, eps))
        assert actions.min() >= 0 and actions.max() < A
        # a random action is the greedy one with probability 1/A
        assert np.mean(actions != greedy) == pytest.approx(eps * (A - 1) / A, abs=0.02)


# ---------------------------------------------------------------------------------------------
# Environment wrapper: own auto-reset keeps the true final observation, own time limit
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("six", [False, True])
def test_vec_env_termination_and_time_limit(six):
    venv = pqn.VecEnv(CounterEnv(terminate_at=3, six=six), CounterParams(5), num_envs=2)
    state = venv.reset(jax.random.PRNGKey(0))
    uid0 = np.asarray(state.obs[:, 0, 0, 1])
    outs = []
    for i in range(8):
        state, out = venv.step(state, jnp.array([0, 1]), jax.random.PRNGKey(i))
        outs.append(out)
    assert [bool(o.terminated[0]) for o in outs] == [False, False, True, False, False, True,
                                                     False, False]
    assert not any(bool(o.truncated[0]) for o in outs)
    assert float(outs[2].next_obs[0, 0, 0, 0]) == 3.0  # true final observation ...
    assert float(outs[2].obs[0, 0, 0, 0]) == 0.0  # ... and the reset one to act on next
    assert float(outs[2].obs[0, 0, 0, 1]) != uid0[0]  # a fresh reset
    assert float(outs[2].episode_return[0]) == 1 + 2 + 3
    assert float(outs[2].episode_return[1]) == (1 + 1) + (2 + 1) + (3 + 1)
    assert float(outs[1].episode_return[0]) == 0.0
    assert outs[0].obs.dtype == jnp.float32

    venv = pqn.VecEnv(CounterEnv(six=six), CounterParams(4), num_envs=2)
    state = venv.reset(jax.random.PRNGKey(1))
    outs = []
    for i in range(9):
        state, out = venv.step(state, jnp.zeros(2, jnp.int32), jax.random.PRNGKey(i))
        outs.append(out)
    assert [bool(o.truncated[1]) for o in outs] == [False, False, False, True] * 2 + [False]
    assert not any(bool(o.terminated[1]) for o in outs)
    assert float(outs[3].next_obs[1, 0, 0, 0]) == 4.0  # true final observation, not the reset
    assert float(outs[3].obs[1, 0, 0, 0]) == 0.0
    assert float(outs[3].episode_return[1]) == 1 + 2 + 3 + 4


def rollout(venv, actions, seed=0):
    """Step `venv` through actions [T, N] in one scan; the stacked Step outputs."""
    keys = jax.random.split(jax.random.PRNGKey(seed), actions.shape[0] + 1)

    def step(state, x):
        return venv.step(state, *x)

    return jax.jit(lambda a: jax.lax.scan(step, venv.reset(keys[0]), (a, keys[1:]))[1])(actions)


def test_minatar_step_env_reports_only_the_games_own_end():
    """Freeway never ends by itself: with a 6-step limit it is truncated, never terminated.
    Breakout under random play terminates (ball lost) well before its 1000-step limit, and the
    final observation kept is the game's, not the reset one."""
    env, params = gymnax.make("Freeway-MinAtar")
    venv = pqn.VecEnv(env, params.replace(max_steps_in_episode=6), num_envs=3)
    out = rollout(venv, jnp.ones((12, 3), jnp.int32))
    assert not out.terminated.any()
    np.testing.assert_array_equal(out.truncated.all(1), np.arange(12) % 6 == 5)

    env, params = gymnax.make("Breakout-MinAtar")
    venv = pqn.VecEnv(env, params, num_envs=16)
    rng = np.random.default_rng()
    out = rollout(venv, jnp.asarray(rng.integers(0, 3, size=(200, 16))), int(rng.integers(1000)))
    assert out.obs.shape == (200, 16, 10, 10, 4) and out.obs.dtype == jnp.float32
    assert not out.truncated.any() and int(out.terminated.sum()) > 10
    for t, n in zip(*np.nonzero(np.asarray(out.terminated))):
        assert not np.array_equal(np.asarray(out.next_obs[t, n]), np.asarray(out.obs[t, n]))
        assert float(out.episode_return[t, n]) >= 0
    cont = ~np.asarray(out.terminated[:-1])  # where the episode goes on, next_obs = next obs
    np.testing.assert_array_equal(np.asarray(out.next_obs[:-1])[cont], np.asarray(out.obs[:-1])[cont])


# ---------------------------------------------------------------------------------------------
# Config and errors
# ---------------------------------------------------------------------------------------------


def test_default_config_is_the_authors_minatar_preset():
    config = compose(config_name="pqn_minatar")
    alg = config["alg"]
    assert config["env"] == "Breakout-MinAtar" and config["wandb"]["mode"] == "disabled"
    assert alg["total_timesteps"] == 10_000_000 and isinstance(alg["total_timesteps"], int)
    assert (alg["num_envs"], alg["num_steps"], alg["num_epochs"], alg["num_minibatches"]) == (
        128, 32, 2, 32)
    assert (alg["conv_filters"], alg["conv_kernel"], alg["hidden"]) == (16, 3, 128)
    assert (alg["lr"], alg["lr_end"], alg["max_grad_norm"]) == (5e-4, 0.0, 10.0)
    assert (alg["gamma"], alg["lam"]) == (0.99, 0.65)
    assert (alg["eps_start"], alg["eps_end"], alg["eps_decay_fraction"]) == (1.0, 0.05, 0.1)
    assert alg["truncation"] == "bootstrap" and alg["num_eval_envs"] == 128
    over = compose(config_name="pqn_minatar", overrides=["env=Freeway-MinAtar", "alg.lr=1e-3"])
    assert over["env"] == "Freeway-MinAtar" and over["alg"]["lr"] == 1e-3
    for game in pqn.GAMES:
        env, params = gymnax.make(game)
        assert params.max_steps_in_episode > 0


@pytest.mark.parametrize("override, fragment", [
    (["alg.num_minibatches=3"], "not divisible by alg.num_minibatches"),
    (["alg.total_timesteps=16"], "smaller than one update"),
    (["alg.num_envs=0"], "alg.num_envs must be a positive"),
    (["alg.num_steps=-4"], "alg.num_steps must be a positive"),
    (["alg.hidden=0"], "alg.hidden must be a positive"),
    (["num_seeds=0"], "num_seeds must be a positive"),
    (["num_evals=0"], "num_evals must be a positive"),
    (["alg.truncation=ignore"], "alg.truncation must be"),
    (["alg.eps_decay_fraction=0"], "alg.eps_decay_fraction must lie in"),
])
def test_bad_settings_fail_in_one_sentence(override, fragment):
    with pytest.raises(pqn.ConfigError, match=fragment) as err:
        pqn.make_train(config_of("alg.total_timesteps=1024", *override))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_unknown_env_lists_valid_names():
    config = config_of("alg.total_timesteps=1024")
    config["env"] = "Pong-MinAtar"
    with pytest.raises(pqn.ConfigError) as err:
        pqn.make_train(config)
    message = str(err.value)
    assert message.startswith("Unknown env 'Pong-MinAtar'; valid names are: ")
    assert all(game in message for game in pqn.GAMES) and message.count(". ") == 0


def test_command_line_reports_config_errors_in_one_line(tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "purejaxql" / "pqn_minatar.py"), "env=Seaquest-MinAtar",
         f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert result.stderr.strip().splitlines()[-1].startswith("Unknown env 'Seaquest-MinAtar'")
    assert "Traceback" not in result.stderr


def test_wandb_is_optional(tmp_path):
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed")
    except ImportError:
        pass
    with pytest.raises(pqn.ConfigError, match="wandb is not installed"):
        pqn.run(config_of("alg.total_timesteps=1024", "wandb.mode=offline"), tmp_path)


def test_nan_stops_with_the_step_and_quantity_after_saving_metrics(tmp_path):
    config = config_of("alg.total_timesteps=256", "num_evals=4")
    sizes = pqn.schedule_sizes(config)
    assert sizes["updates_per_chunk"] == 2 and sizes["batch"] == 32
    logger = pqn.RunLogger(config, sizes, tmp_path, print_fn=lambda *_: None)
    # episodes never end, so the reward turns NaN at env step 3 of every env: in update 1
    env = (CounterEnv(nan_from=3), CounterParams(100))
    train = pqn.make_train(config, log_fn=logger, env=env)
    with pytest.raises(Exception, match=r"Training diverged: the TD loss became NaN/Inf by update 2 "
                                        r"\(env step 64\)"):
        jax.block_until_ready(jax.jit(train)(0))
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("seed,update,env_steps,wall_time,eval_return,train_return")
    assert len(lines) == 2


# ---------------------------------------------------------------------------------------------
# End to end: shapes, reproducibility, learning Breakout, the run directory
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_train():
    """One compiled tiny run shared by the tests below: 6 updates, 3 chunks, 2 seeds."""
    config = config_of("alg.total_timesteps=192", "num_evals=3", "num_seeds=2",
                       "alg.eps_decay_fraction=1.0")
    return jax.jit(pqn.make_train(config))


def test_a_few_updates_give_finite_metrics_of_the_right_shape(tiny_train):
    ts, metrics = tiny_train(0)
    for key in ("td_loss", "q_mean", "target_mean", "eval_return", "epsilon", "lr"):
        assert metrics[key].shape == (3, 2), key
        assert np.isfinite(np.asarray(metrics[key])).all(), key
    np.testing.assert_array_equal(ts.update, [6, 6])
    conv = ts.params["params"]["Conv_0"]["kernel"]
    assert conv.shape == (2, 3, 3, 4, 4)  # seeds, 3x3, Breakout's 4 channels, 4 filters
    assert ts.params["params"]["Dense_1"]["kernel"].shape == (2, 16, 3)  # 3 Breakout actions
    assert not np.array_equal(conv[0], conv[1])  # each seed has its own network
    assert ts.env_state.obs.shape == (2, 8, 10, 10, 4)
    # epsilon of the last update of each chunk (updates 1, 3, 5 of 6), lr after each chunk
    np.testing.assert_allclose(np.asarray(metrics["epsilon"])[:, 0],
                               [1.0 - 0.95 * u / 6 for u in (1, 3, 5)], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(metrics["lr"])[:, 1],
                               [5e-4 * (1 - u / 6) for u in (2, 4, 6)], rtol=1e-5, atol=1e-9)


def test_same_seed_reproduces_identical_metrics(tiny_train):
    ta, ma = tiny_train(3)
    tb, mb = tiny_train(3)
    for key in ma:
        np.testing.assert_array_equal(np.asarray(ma[key]), np.asarray(mb[key]))
    for a, b in zip(jax.tree.leaves(ta.params), jax.tree.leaves(tb.params)):
        np.testing.assert_array_equal(a, b)
    _, mc = tiny_train(4)
    assert not np.array_equal(np.asarray(ma["td_loss"]), np.asarray(mc["td_loss"]))
    # seed i of a vmapped run is the run labelled seed + i: train(3)'s second seed is train(4)'s first
    for key in ma:
        np.testing.assert_allclose(np.asarray(ma[key])[:, 1], np.asarray(mc[key])[:, 0],
                                   rtol=1e-5, atol=1e-6, err_msg=key)


LEARN = ["alg.num_envs=64", "alg.num_steps=16", "alg.num_minibatches=8", "alg.num_epochs=2",
         "alg.conv_filters=16", "alg.hidden=64", "alg.num_eval_envs=32", "alg.lr=1e-3",
         "alg.total_timesteps=200000", "num_evals=1"]


def random_policy_return(game="Breakout-MinAtar", episodes=64):
    """Mean return of one full episode per env under uniformly random actions."""
    env, params = gymnax.make(game)
    venv = pqn.VecEnv(env, params, episodes)
    num_actions = env.action_space(params).n

    def step(carry, key):
        state, ret, alive = carry
        k_act, k_env = jax.random.split(key)
        state, out = venv.step(state, jax.random.randint(k_act, (episodes,), 0, num_actions), k_env)
        return (state, ret + alive * out.reward, alive & ~(out.terminated | out.truncated)), None

    rng = jax.random.PRNGKey(int(np.random.default_rng().integers(1 << 30)))
    carry = (venv.reset(rng), jnp.zeros(episodes), jnp.ones(episodes, bool))
    (_, ret, alive), _ = jax.jit(lambda c: jax.lax.scan(
        step, c, jax.random.split(rng, venv.max_steps)))(carry)
    assert not alive.any()
    return float(ret.mean())


def test_learns_breakout_far_better_than_random():
    random_return = random_policy_return()
    config = compose(config_name="pqn_minatar", overrides=LEARN)
    _, metrics = jax.jit(pqn.make_train(config))(0)
    learned = float(np.asarray(metrics["eval_return"])[-1, 0])
    assert random_return < 1.5
    # measured on 2 CPU cores: random 0.2-0.5; learned 6.5, 7.7, 7.0, 7.6 after 200k steps
    # (seeds 0-3, vmapped in one run)
    assert learned > 4 * random_return + 2.0, (learned, random_return)


def test_run_writes_the_run_directory(tmp_path):
    config = config_of("alg.total_timesteps=256", "num_evals=2", "num_seeds=2", "seed=5")
    summary = pqn.run(config, tmp_path)
    assert {p.name for p in tmp_path.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                                   "params_seed5.safetensors",
                                                   "params_seed6.safetensors"}
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2  # header + (2 evals x 2 seeds)
    assert rows[0].split(",") == pqn.METRIC_FIELDS
    assert [r.split(",")[0] for r in rows[1:]] == ["5", "6", "5", "6"]
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["env_steps"] == 256 and saved["seeds"] == [5, 6]
    assert len(saved["final_eval_return"]) == 2 and np.isfinite(saved["final_eval_std"])
    assert saved["steps_per_second"] > 0 and saved["backend"] == jax.default_backend()
    assert summary == saved
    import yaml

    assert yaml.safe_load((tmp_path / "config.yaml").read_text()) == config
    from safetensors.numpy import load_file

    tensors = load_file(str(tmp_path / "params_seed6.safetensors"))
    assert tensors["q/Conv_0/kernel"].shape == (3, 3, 4, 4)
    assert tensors["q/Dense_1/kernel"].shape == (16, 3)
    assert {k.split("/")[1] for k in tensors} == {"Conv_0", "LayerNorm_0", "Dense_0",
                                                 "LayerNorm_1", "Dense_1"}
