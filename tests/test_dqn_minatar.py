"""Tests of purejaxql/dqn_minatar.py: Double-DQN targets, losses, schedules and the replay buffer
against slow NumPy references, the environment wrapper (the same as pqn_minatar.py's), config and
error handling, learning Breakout-MinAtar end to end, and the run directory in the shared format."""

import json
import subprocess
import sys

import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, compose
from test_pqn_minatar import CounterEnv, CounterParams, random_policy_return, rollout

from purejaxql import compare
from purejaxql import dqn_minatar as dqn
from purejaxql import pqn_minatar as pqn

TINY = ["alg.num_envs=8", "alg.num_steps=2", "alg.num_grad_steps=2", "alg.batch_size=16",
        "alg.buffer_size=64", "alg.learning_starts=32", "alg.conv_filters=4", "alg.hidden=16",
        "alg.num_eval_envs=4"]


def config_of(*overrides):
    config = compose(config_name="dqn_minatar", overrides=TINY + list(overrides))
    for key in ("total_timesteps", "buffer_size", "learning_starts"):
        config["alg"][key] = int(float(config["alg"][key]))
    return config


# ---------------------------------------------------------------------------------------------
# Double-DQN targets against NumPy loops
# ---------------------------------------------------------------------------------------------


def reference_double_q(rewards, q_online, q_target, terminal, gamma):
    out = np.zeros(len(rewards))
    for i in range(len(rewards)):
        if terminal[i]:
            out[i] = rewards[i]
        else:
            best = max(range(q_online.shape[1]), key=lambda a: q_online[i, a])
            out[i] = rewards[i] + gamma * q_target[i, best]
    return out


def test_double_q_targets_match_numpy_reference():
    rng = np.random.default_rng()
    B, A, gamma = 64, 4, 0.97
    for _ in range(3):
        r, qo, qt = rng.normal(size=B), rng.normal(size=(B, A)), rng.normal(size=(B, A))
        term = rng.random(B) < 0.3
        got = dqn.double_q_targets(jnp.asarray(r), jnp.asarray(qo), jnp.asarray(qt),
                                   jnp.asarray(term), gamma)
        np.testing.assert_allclose(got, reference_double_q(r, qo, qt, term, gamma),
                                   rtol=1e-5, atol=1e-5)
        # the double target is not the max of the target network (that is plain DQN) ...
        assert not np.allclose(got, r + gamma * (1 - term) * qt.max(1))
        # ... which the same function gives when the target network also picks the action
        plain = dqn.double_q_targets(jnp.asarray(r), jnp.asarray(qt), jnp.asarray(qt),
                                     jnp.asarray(term), gamma)
        np.testing.assert_allclose(plain, r + gamma * (1 - term) * qt.max(1), rtol=1e-5,
                                   atol=1e-5)


@pytest.mark.parametrize("truncation", ["bootstrap", "terminal"])
@pytest.mark.parametrize("double", [True, False])
def test_batch_targets_bootstrap_from_the_true_next_obs(truncation, double):
    """Sampled-batch targets with random linear online and target Q-functions against a per-sample
    loop: terminations never bootstrap, truncations bootstrap unless truncation='terminal'."""
    rng = np.random.default_rng()
    B, D, A, gamma = 40, 6, 3, 0.99
    W_on, W_tg = rng.normal(size=(A, D)), rng.normal(size=(A, D))
    next_obs, rewards = rng.normal(size=(B, D)), rng.normal(size=B)
    term = rng.random(B) < 0.25
    trunc = (rng.random(B) < 0.3) & ~term
    assert term.any() and trunc.any() and (~term & ~trunc).any()
    expected = np.zeros(B)
    for i in range(B):
        q_on, q_tg = W_on @ next_obs[i], W_tg @ next_obs[i]
        pick = int(np.argmax(q_on if double else q_tg))
        stop = term[i] or (truncation == "terminal" and trunc[i])
        expected[i] = rewards[i] + (0.0 if stop else gamma * q_tg[pick])
    batch = dqn.Transition(jnp.zeros((B, D)), jnp.zeros(B, jnp.int32), jnp.asarray(rewards),
                           jnp.asarray(next_obs), jnp.asarray(term), jnp.asarray(trunc))
    got = dqn.batch_targets(lambda x: x @ jnp.asarray(W_on).T, lambda x: x @ jnp.asarray(W_tg).T,
                            batch, gamma, truncation, double)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Loss, target-network update, epsilon schedule, epsilon-greedy
# ---------------------------------------------------------------------------------------------


def test_td_loss_huber_and_mse_match_formulas():
    rng = np.random.default_rng()
    q, a = rng.normal(size=(50, 4)) * 2, rng.integers(0, 4, size=50)
    g = rng.normal(size=50) * 2  # errors on both sides of the Huber kink at |d| = 1
    d = q[np.arange(50), a] - g
    assert (np.abs(d) > 1).any() and (np.abs(d) < 1).any()
    huber = np.mean([0.5 * x ** 2 if abs(x) <= 1 else abs(x) - 0.5 for x in d])
    loss, chosen = dqn.td_loss(jnp.asarray(q), jnp.asarray(a), jnp.asarray(g), "huber")
    assert float(loss) == pytest.approx(huber, rel=1e-5)
    np.testing.assert_allclose(chosen, q[np.arange(50), a], rtol=1e-6)
    loss, _ = dqn.td_loss(jnp.asarray(q), jnp.asarray(a), jnp.asarray(g), "mse")
    assert float(loss) == pytest.approx(np.mean(0.5 * d ** 2), rel=1e-5)


def test_update_target_hard_copy_and_polyak():
    rng = np.random.default_rng()
    target = {"w": jnp.asarray(rng.normal(size=(3, 2))), "b": jnp.asarray(rng.normal(size=2))}
    online = {"w": jnp.asarray(rng.normal(size=(3, 2))), "b": jnp.asarray(rng.normal(size=2))}
    kept = dqn.update_target(target, online, 1.0, jnp.asarray(False))
    copied = dqn.update_target(target, online, 1.0, jnp.asarray(True))
    mixed = dqn.update_target(target, online, 0.1, jnp.asarray(True))
    for k in target:
        np.testing.assert_array_equal(kept[k], target[k])
        np.testing.assert_array_equal(copied[k], online[k])
        np.testing.assert_allclose(mixed[k], 0.1 * np.asarray(online[k]) + 0.9 * np.asarray(target[k]),
                                   rtol=1e-6)


def test_epsilon_decays_linearly_then_stays():
    start, end, frac = 1.0, 0.05, 0.1
    for p in np.linspace(0, 1, 21):
        expected = start + (end - start) * min(p / frac, 1.0)
        assert float(dqn.epsilon(p, start, end, frac)) == pytest.approx(expected, abs=1e-6)
    assert float(dqn.epsilon(0.05, start, end, frac)) == pytest.approx(0.525, abs=1e-6)


def test_eps_greedy_explores_at_the_given_rate():
    rng = np.random.default_rng()
    n, A = 20000, 4
    q = jnp.asarray(rng.normal(size=(n, A)))
    greedy = np.argmax(np.asarray(q), -1)
    key = jax.random.PRNGKey(int(rng.integers(1 << 30)))
    np.testing.assert_array_equal(dqn.eps_greedy(key, q, 0.0), greedy)
    for eps in (0.3, 1.0):
        actions = np.asarray(dqn.eps_greedy(key, q, eps))
        assert actions.min() >= 0 and actions.max() < A
        assert np.mean(actions != greedy) == pytest.approx(eps * (A - 1) / A, abs=0.02)


# ---------------------------------------------------------------------------------------------
# Replay buffer: flashbax's item buffer as the script uses it
# ---------------------------------------------------------------------------------------------


def test_buffer_keeps_the_last_transitions_and_samples_only_those():
    """Transitions numbered 0, 1, 2, ... (in the reward field) go in as the script adds them
    (flat batches of num_envs * num_steps); samples come only from what was added and, once the
    buffer wrapped around, only from the last buffer_size; every stored field stays together."""
    size, per_add, batch, draws = 50, 12, 50, 80
    buffer = dqn.make_buffer(size, batch)
    add = jax.jit(buffer.add)
    # `draws` batches at once, flattened: 4000 transitions sampled with replacement
    sample = jax.jit(lambda state, key: jax.tree.map(
        lambda x: x.reshape((-1,) + x.shape[2:]),
        jax.vmap(buffer.sample, in_axes=(None, 0))(state, jax.random.split(key, draws))))
    state = buffer.init(dqn.example_transition((2, 2, 1)))
    rng = np.random.default_rng()
    for i in range(9):
        ids = np.arange(i * per_add, (i + 1) * per_add)
        items = dqn.Transition(
            jnp.asarray(np.broadcast_to(ids[:, None, None, None], (per_add, 2, 2, 1)), jnp.float32),
            jnp.asarray(ids % 3, jnp.int32), jnp.asarray(ids, jnp.float32),
            jnp.asarray(np.broadcast_to(ids[:, None, None, None] + 0.5, (per_add, 2, 2, 1)),
                        jnp.float32),
            jnp.asarray(ids % 2 == 0), jnp.asarray(ids % 5 == 0))
        state = add(state, items)
        added = (i + 1) * per_add
        valid = set(range(max(0, added - size), added))
        got = sample(state, jax.random.PRNGKey(int(rng.integers(1 << 30)))).experience
        ids_got = np.asarray(got.reward).astype(int)
        assert set(ids_got) <= valid
        assert len(set(ids_got)) == len(valid)  # 4000 uniform draws hit every stored item
        np.testing.assert_array_equal(np.asarray(got.obs)[:, 0, 0, 0], ids_got)
        np.testing.assert_array_equal(np.asarray(got.next_obs)[:, 1, 1, 0], ids_got + 0.5)
        np.testing.assert_array_equal(np.asarray(got.action), ids_got % 3)
        np.testing.assert_array_equal(np.asarray(got.terminated), ids_got % 2 == 0)
        np.testing.assert_array_equal(np.asarray(got.truncated), ids_got % 5 == 0)
    # uniform over the stored items: each of the 50 should get about 80 of the 4000 draws
    counts = np.bincount(ids_got - ids_got.min(), minlength=size)
    assert counts.min() > 40 and counts.max() < 130


def test_first_learning_iteration():
    alg = dict(num_envs=8, num_steps=2, learning_starts=32, batch_size=16)
    assert dqn.first_learning_iteration(alg) == 1  # buffer holds 32 after iteration 1
    assert dqn.first_learning_iteration({**alg, "learning_starts": 33}) == 2
    assert dqn.first_learning_iteration({**alg, "learning_starts": 0}) == 0
    assert dqn.first_learning_iteration({**alg, "learning_starts": 0, "batch_size": 40}) == 2


# ---------------------------------------------------------------------------------------------
# Environment wrapper (a copy of pqn_minatar.py's): true final observation, own time limit
# ---------------------------------------------------------------------------------------------
# The two checks take the wrapper class, so test_ppo_minatar.py runs them on its copy too.


def check_vec_env_counter(VecEnv, six):
    """CounterEnv: terminates at t = 3 (time limit 5), then never terminates (time limit 4)."""
    venv = VecEnv(CounterEnv(terminate_at=3, six=six), CounterParams(5), num_envs=2)
    state = venv.reset(jax.random.PRNGKey(0))
    uid0 = np.asarray(state.obs[:, 0, 0, 1])
    outs = []
    for i in range(8):
        state, out = venv.step(state, jnp.array([0, 1]), jax.random.PRNGKey(i))
        outs.append(out)
    assert [bool(o.terminated[0]) for o in outs] == [False, False, True] * 2 + [False, False]
    assert not any(bool(o.truncated[0]) for o in outs)
    assert float(outs[2].next_obs[0, 0, 0, 0]) == 3.0  # true final observation ...
    assert float(outs[2].obs[0, 0, 0, 0]) == 0.0  # ... and the reset one to act on next
    assert float(outs[2].obs[0, 0, 0, 1]) != uid0[0]  # a fresh reset
    assert float(outs[2].episode_return[0]) == 1 + 2 + 3
    assert float(outs[2].episode_return[1]) == (1 + 1) + (2 + 1) + (3 + 1)
    assert float(outs[1].episode_return[0]) == 0.0
    assert outs[0].obs.dtype == jnp.float32

    venv = VecEnv(CounterEnv(six=six), CounterParams(4), num_envs=2)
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


def check_vec_env_minatar(VecEnv):
    """Freeway never ends by itself: with a 6-step limit it is truncated, never terminated.
    Breakout under random play terminates well before its time limit; the final observation
    kept is the game's, and where the episode goes on next_obs is the observation to act on."""
    env, params = gymnax.make("Freeway-MinAtar")
    out = rollout(VecEnv(env, params.replace(max_steps_in_episode=6), 3),
                  jnp.ones((12, 3), jnp.int32))
    assert not out.terminated.any()
    np.testing.assert_array_equal(out.truncated.all(1), np.arange(12) % 6 == 5)

    env, params = gymnax.make("Breakout-MinAtar")
    rng = np.random.default_rng()
    out = rollout(VecEnv(env, params, 16), jnp.asarray(rng.integers(0, 3, size=(200, 16))),
                  int(rng.integers(1000)))
    assert out.obs.shape == (200, 16, 10, 10, 4) and out.obs.dtype == jnp.float32
    assert not out.truncated.any() and int(out.terminated.sum()) > 10
    for t, n in zip(*np.nonzero(np.asarray(out.terminated))):
        assert not np.array_equal(np.asarray(out.next_obs[t, n]), np.asarray(out.obs[t, n]))
    cont = ~np.asarray(out.terminated)
    np.testing.assert_array_equal(np.asarray(out.next_obs)[cont], np.asarray(out.obs)[cont])


@pytest.mark.parametrize("six", [False, True])
def test_vec_env_termination_and_time_limit(six):
    check_vec_env_counter(dqn.VecEnv, six)


def test_vec_env_on_minatar_games():
    check_vec_env_minatar(dqn.VecEnv)


# ---------------------------------------------------------------------------------------------
# Config and errors
# ---------------------------------------------------------------------------------------------


def test_default_config_is_the_documented_preset():
    config = compose(config_name="dqn_minatar")
    alg = config["alg"]
    assert config["env"] == "Breakout-MinAtar" and config["wandb"]["mode"] == "disabled"
    assert alg["total_timesteps"] == 10_000_000 and isinstance(alg["total_timesteps"], int)
    assert (alg["num_envs"], alg["num_steps"], alg["num_grad_steps"], alg["batch_size"]) == (
        128, 4, 8, 128)
    assert (alg["buffer_size"], alg["learning_starts"], alg["target_update_interval"],
            alg["tau"]) == (100_000, 5000, 1000, 1.0)
    assert alg["double"] is True and alg["loss"] == "huber" and alg["layer_norm"] is False
    assert (alg["conv_filters"], alg["conv_kernel"], alg["hidden"]) == (16, 3, 128)
    assert (alg["lr"], alg["lr_end"], alg["max_grad_norm"], alg["gamma"]) == (
        2.5e-4, 2.5e-4, 10.0, 0.99)
    assert (alg["eps_start"], alg["eps_end"], alg["eps_decay_fraction"]) == (1.0, 0.05, 0.1)
    assert alg["truncation"] == "bootstrap" and alg["num_eval_envs"] == 128
    # equal compute with the PQN preset: about as many gradient steps, of the same minibatch size
    q = compose(config_name="pqn_minatar")["alg"]
    pqn_batch = q["num_envs"] * q["num_steps"]
    pqn_grad_steps = q["total_timesteps"] // pqn_batch * q["num_epochs"] * q["num_minibatches"]
    grad_steps = dqn.schedule_sizes(config)["grad_steps"]
    assert abs(grad_steps - pqn_grad_steps) / pqn_grad_steps < 0.01
    assert alg["batch_size"] == pqn_batch // q["num_minibatches"]
    over = compose(config_name="dqn_minatar", overrides=["env=Freeway-MinAtar", "alg.lr=1e-3"])
    assert over["env"] == "Freeway-MinAtar" and over["alg"]["lr"] == 1e-3
    assert dqn.GAMES == pqn.GAMES


@pytest.mark.parametrize("override, fragment", [
    (["alg.total_timesteps=8"], "smaller than one iteration"),
    (["alg.batch_size=65"], "alg.batch_size = 65 is larger than alg.buffer_size"),
    (["alg.num_envs=40"], "transitions per iteration do not fit in alg.buffer_size"),
    (["alg.learning_starts=2000"], "leaves no gradient steps"),
    (["alg.learning_starts=-1"], "alg.learning_starts must be >= 0"),
    (["alg.num_envs=0"], "alg.num_envs must be a positive"),
    (["alg.num_grad_steps=0"], "alg.num_grad_steps must be a positive"),
    (["alg.target_update_interval=0"], "alg.target_update_interval must be a positive"),
    (["num_seeds=0"], "num_seeds must be a positive"),
    (["num_evals=0"], "num_evals must be a positive"),
    (["alg.tau=0"], "alg.tau must lie in"),
    (["alg.tau=1.5"], "alg.tau must lie in"),
    (["alg.loss=l1"], "alg.loss must be"),
    (["alg.truncation=ignore"], "alg.truncation must be"),
    (["alg.eps_decay_fraction=0"], "alg.eps_decay_fraction must lie in"),
])
def test_bad_settings_fail_in_one_sentence(override, fragment):
    with pytest.raises(dqn.ConfigError, match=fragment) as err:
        dqn.make_train(config_of("alg.total_timesteps=1024", *override))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_unknown_env_lists_valid_names():
    config = config_of("alg.total_timesteps=1024")
    config["env"] = "Pong-MinAtar"
    with pytest.raises(dqn.ConfigError) as err:
        dqn.make_train(config)
    message = str(err.value)
    assert message.startswith("Unknown env 'Pong-MinAtar'; valid names are: ")
    assert all(game in message for game in dqn.GAMES) and message.count(". ") == 0


def test_command_line_reports_config_errors_in_one_line(tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "purejaxql" / "dqn_minatar.py"), "alg.batch_size=200000",
         f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert result.stderr.strip().splitlines()[-1].startswith(
        "alg.batch_size = 200000 is larger than alg.buffer_size = 100000")
    assert "Traceback" not in result.stderr


def test_wandb_is_optional(tmp_path):
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed")
    except ImportError:
        pass
    with pytest.raises(dqn.ConfigError, match="wandb is not installed"):
        dqn.run(config_of("alg.total_timesteps=1024", "wandb.mode=offline"), tmp_path)


def test_nan_stops_with_the_step_and_quantity_after_saving_metrics(tmp_path):
    config = config_of("alg.total_timesteps=128", "num_evals=4", "alg.learning_starts=0")
    sizes = dqn.schedule_sizes(config)
    assert sizes["updates_per_chunk"] == 2 and sizes["batch"] == 16
    logger = dqn.RunLogger(config, sizes, tmp_path, print_fn=lambda *_: None)
    # episodes never end; the reward turns NaN from env step 5 of every env on (iteration 2, in
    # the second chunk of two iterations), and the minibatches drawn then hold NaN rewards with
    # near certainty (16 of the 48 stored transitions are NaN, then 32 of 64; 4 draws of 16)
    env = (CounterEnv(nan_from=5), CounterParams(100))
    train = dqn.make_train(config, log_fn=logger, env=env)
    with pytest.raises(Exception, match=r"Training diverged: the TD loss became NaN/Inf by update 4 "
                                        r"\(env step 64\)"):
        jax.block_until_ready(jax.jit(train)(0))
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("seed,update,env_steps,wall_time,eval_return,train_return")
    assert len(lines) == 3  # header, the first chunk's row, and the diverged chunk's row


# ---------------------------------------------------------------------------------------------
# End to end: shapes, learning start, target network, reproducibility, learning, run directory
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_train():
    """One compiled tiny run shared by the tests below: 8 iterations of 16 env steps in 4 chunks,
    2 seeds; gradient steps from iteration 1 on (32 transitions stored); the target network
    copied after every gradient step."""
    config = config_of("alg.total_timesteps=128", "num_evals=4", "num_seeds=2",
                       "alg.eps_decay_fraction=1.0", "alg.target_update_interval=1",
                       "alg.lr_end=0.0")
    return config, jax.jit(dqn.make_train(config))


def test_a_few_iterations_give_finite_metrics_of_the_right_shape(tiny_train):
    config, train = tiny_train
    sizes = dqn.schedule_sizes(config)
    assert (sizes["num_updates"], sizes["first_learning_update"], sizes["grad_steps"]) == (8, 1, 14)
    ts, metrics = train(0)
    for key in ("td_loss", "q_mean", "target_mean", "eval_return", "epsilon", "lr"):
        assert metrics[key].shape == (4, 2), key
        assert np.isfinite(np.asarray(metrics[key])).all(), key
    np.testing.assert_array_equal(ts.update, [8, 8])
    np.testing.assert_array_equal(ts.grad_steps, [14, 14])  # 7 iterations x 2 gradient steps
    conv = ts.params["params"]["Conv_0"]["kernel"]
    assert conv.shape == (2, 3, 3, 4, 4)  # seeds, 3x3, Breakout's 4 channels, 4 filters
    assert ts.params["params"]["Dense_1"]["kernel"].shape == (2, 16, 3)  # 3 Breakout actions
    assert not np.array_equal(conv[0], conv[1])  # each seed has its own network
    # target_update_interval=1, tau=1: the target network is the online one after every step
    for a, b in zip(jax.tree.leaves(ts.params), jax.tree.leaves(ts.target_params)):
        np.testing.assert_array_equal(a, b)
    # each seed's buffer is full: the last 64 of its 128 transitions
    assert ts.buffer_state.experience.obs.shape == (2, 1, 64, 10, 10, 4)
    assert bool(ts.buffer_state.is_full.all())
    # epsilon of the last iteration of each chunk (iterations 1, 3, 5, 7 of 8)
    np.testing.assert_allclose(np.asarray(metrics["epsilon"])[:, 0],
                               [1.0 - 0.95 * u / 8 for u in (1, 3, 5, 7)], rtol=1e-5)
    # lr linear from 2.5e-4 to 0 over the 14 gradient steps, read after each chunk
    np.testing.assert_allclose(np.asarray(metrics["lr"])[:, 1],
                               [2.5e-4 * (1 - g / 14) for g in (2, 6, 10, 14)], rtol=1e-5,
                               atol=1e-9)


def test_same_seed_reproduces_identical_metrics(tiny_train):
    _, train = tiny_train
    ta, ma = train(3)
    tb, mb = train(3)
    for key in ma:
        np.testing.assert_array_equal(np.asarray(ma[key]), np.asarray(mb[key]))
    for a, b in zip(jax.tree.leaves(ta.params), jax.tree.leaves(tb.params)):
        np.testing.assert_array_equal(a, b)
    _, mc = train(4)
    assert not np.array_equal(np.asarray(ma["td_loss"]), np.asarray(mc["td_loss"]))
    # seed i of a vmapped run is the run labelled seed + i: train(3)'s second seed is train(4)'s first
    for key in ma:
        np.testing.assert_allclose(np.asarray(ma[key])[:, 1], np.asarray(mc[key])[:, 0],
                                   rtol=1e-5, atol=1e-6, err_msg=key)


# 781 iterations of 256 env steps, 8 gradient steps of 64 each (replay ratio 2), target network
# copied every 100 gradient steps; learning starts after the preset's 5000 transitions
LEARN = ["alg.num_envs=64", "alg.num_steps=4", "alg.num_grad_steps=8", "alg.batch_size=64",
         "alg.hidden=64", "alg.lr=1e-3", "alg.lr_end=1e-3", "alg.target_update_interval=100",
         "alg.num_eval_envs=32", "alg.total_timesteps=200000", "num_evals=1"]


def test_learns_breakout_far_better_than_random():
    random_return = random_policy_return()
    config = compose(config_name="dqn_minatar", overrides=LEARN)
    _, metrics = jax.jit(dqn.make_train(config))(0)
    learned = float(np.asarray(metrics["eval_return"])[-1, 0])
    assert random_return < 1.5
    # measured on 2 CPU cores: random 0.2-0.5; learned 6.0, 9.0, 5.6, 6.4 after 200k steps
    # (seeds 0-3, vmapped in one run)
    assert learned > 4 * random_return + 2.0, (learned, random_return)


# pqn_minatar.py's summary.json keys; the baselines add `algorithm` for purejaxql/compare.py
PQN_SUMMARY_KEYS = {"env", "seeds", "final_eval_return", "final_eval_mean", "final_eval_std",
                    "env_steps", "train_seconds", "compile_seconds", "steps_per_second", "device",
                    "backend"}


def test_run_writes_the_run_directory_in_the_shared_format(tmp_path):
    config = config_of("alg.total_timesteps=128", "num_evals=2", "num_seeds=2", "seed=5")
    run_dir = tmp_path / "some" / "where"
    summary = dqn.run(config, run_dir)
    assert {p.name for p in run_dir.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                                  "params_seed5.safetensors",
                                                  "params_seed6.safetensors"}
    rows = (run_dir / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2  # header + (2 evals x 2 seeds)
    assert rows[0].split(",") == dqn.METRIC_FIELDS == pqn.METRIC_FIELDS
    assert [r.split(",")[0] for r in rows[1:]] == ["5", "6", "5", "6"]
    saved = json.loads((run_dir / "summary.json").read_text())
    assert set(saved) == PQN_SUMMARY_KEYS | {"algorithm"} and saved["algorithm"] == "dqn_minatar"
    assert saved["env_steps"] == 128 and saved["seeds"] == [5, 6]
    assert len(saved["final_eval_return"]) == 2 and np.isfinite(saved["final_eval_std"])
    assert saved["steps_per_second"] > 0 and saved["backend"] == jax.default_backend()
    assert summary == saved
    import yaml

    assert yaml.safe_load((run_dir / "config.yaml").read_text()) == config
    from safetensors.numpy import load_file

    tensors = load_file(str(run_dir / "params_seed6.safetensors"))
    assert tensors["q/Conv_0/kernel"].shape == (3, 3, 4, 4)
    assert tensors["q/Dense_1/kernel"].shape == (16, 3)
    # compare.py reads it, as its own algorithm, next to a PQN run directory of the same task
    pqn_dir = tmp_path / "pqn_minatar" / "Breakout-MinAtar"
    pqn_dir.mkdir(parents=True)
    (pqn_dir / "metrics.csv").write_text(
        ",".join(pqn.METRIC_FIELDS) + "\n" + "0,1,128,1.0,3.0,1.0,4,0.1,0.2,0.2,0.5,0.001\n")
    (pqn_dir / "config.yaml").write_text("env: Breakout-MinAtar\n")
    runs = {r["algorithm"]: r for r in compare.load_runs([tmp_path])}
    assert set(runs) == {"dqn_minatar", "pqn_minatar"}
    assert runs["dqn_minatar"]["task"] == "Breakout-MinAtar"
    assert runs["dqn_minatar"]["domain"] == "minatar"
    report = compare.write_report(list(runs.values()), tmp_path / "report").read_text()
    assert "| Breakout-MinAtar | dqn_minatar |" in report
    assert "| Breakout-MinAtar | pqn_minatar |" in report
