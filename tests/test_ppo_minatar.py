"""Tests of purejaxql/ppo_minatar.py: GAE and the PPO loss pieces against slow NumPy references,
the network, the environment wrapper (the same as pqn_minatar.py's), config and error handling,
learning Breakout-MinAtar end to end, and the run directory in the shared format."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, compose
from references import random_episode_ends
from test_dqn_minatar import PQN_SUMMARY_KEYS, check_vec_env_counter, check_vec_env_minatar
from test_pqn_minatar import CounterEnv, CounterParams, random_policy_return

from purejaxql import compare
from purejaxql import pqn_minatar as pqn
from purejaxql import ppo_minatar as ppo

TINY = ["alg.num_envs=8", "alg.num_steps=4", "alg.num_minibatches=2", "alg.num_epochs=1",
        "alg.hidden=[16]", "alg.num_eval_envs=4"]


def config_of(*overrides):
    config = compose(config_name="ppo_minatar", overrides=TINY + list(overrides))
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


# ---------------------------------------------------------------------------------------------
# GAE against a NumPy loop
# ---------------------------------------------------------------------------------------------


def reference_gae(rewards, values, next_values, term, done, gamma, lam):
    """Advantages [T, N], walking back from the end of each env's rollout."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        for t in reversed(range(T)):
            bootstrap = 0.0 if term[t, n] else gamma * next_values[t, n]
            delta = rewards[t, n] + bootstrap - values[t, n]
            carry = 0.0 if (done[t, n] or t == T - 1) else gamma * lam * adv[t + 1, n]
            adv[t, n] = delta + carry
    return adv


def test_gae_matches_numpy_reference():
    rng = np.random.default_rng()
    T, N, gamma, lam = 9, 12, 0.97, 0.95
    for _ in range(3):
        r, v, nv = rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.normal(size=(T, N))
        term, trunc = random_episode_ends(rng, T, N)
        done = term | trunc
        adv, targets = ppo.gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(nv), jnp.asarray(term),
                               jnp.asarray(done), gamma, lam)
        expected = reference_gae(r, v, nv, term, done, gamma, lam)
        np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(targets, expected + v, rtol=1e-5, atol=1e-5)


def test_gae_limits_are_td_error_and_bootstrapped_return():
    """lam = 0: the one-step TD error; lam = 1 without episode ends (so V(s'_t) = V(s_{t+1})):
    the value target is the discounted return bootstrapped from the last next state."""
    rng = np.random.default_rng()
    T, N, gamma = 7, 3, 0.9
    r, v, nv = rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.normal(size=(T, N))
    nv[:-1] = v[1:]
    no = np.zeros((T, N), bool)
    adv0, _ = ppo.gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(nv), no, no, gamma, 0.0)
    np.testing.assert_allclose(adv0, r + gamma * nv - v, rtol=1e-5, atol=1e-5)
    _, g1 = ppo.gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(nv), no, no, gamma, 1.0)
    returns = [sum(gamma ** (k - t) * r[k] for k in range(t, T)) + gamma ** (T - t) * nv[-1]
               for t in range(T)]
    np.testing.assert_allclose(g1, np.array(returns), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("truncation", ["bootstrap", "terminal"])
def test_rollout_advantages_bootstrap_from_the_value_of_the_true_next_obs(truncation):
    """Full advantage pipeline with a random linear value function against a per-step loop. Where
    an episode ended, next_obs (the true final obs) differs from obs[t+1] (a reset obs); the
    reference only ever values next_obs."""
    rng = np.random.default_rng()
    T, N, D, gamma, lam = 8, 7, 5, 0.99, 0.95
    w = rng.normal(size=D)
    obs, next_obs = rng.normal(size=(T, N, D)), rng.normal(size=(T, N, D))
    rewards, values = rng.normal(size=(T, N)), rng.normal(size=(T, N))
    term, trunc = random_episode_ends(rng, T, N)
    done = term | trunc
    next_values = np.array([[w @ next_obs[t, n] for n in range(N)] for t in range(T)])
    terminal = done if truncation == "terminal" else term
    expected = reference_gae(rewards, values, next_values, terminal, done, gamma, lam)

    traj = ppo.Transition(jnp.asarray(obs), jnp.zeros((T, N), jnp.int32), jnp.asarray(rewards),
                          jnp.asarray(next_obs), jnp.asarray(term), jnp.asarray(trunc),
                          jnp.zeros((T, N)), jnp.asarray(values), jnp.zeros((T, N)))
    adv, targets = ppo.rollout_advantages(lambda x: x @ jnp.asarray(w), traj, gamma, lam,
                                          truncation)
    np.testing.assert_allclose(adv, expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(targets, expected + values, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# PPO loss pieces against NumPy
# ---------------------------------------------------------------------------------------------


def np_log_softmax(x):
    z = x - x.max(-1, keepdims=True)
    return z - np.log(np.exp(z).sum(-1, keepdims=True))


def test_log_prob_and_entropy_of_a_categorical():
    rng = np.random.default_rng()
    logits, a = rng.normal(size=(30, 5)) * 3, rng.integers(0, 5, size=30)
    p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    np.testing.assert_allclose(ppo.log_prob_of(jnp.asarray(logits), jnp.asarray(a)),
                               np.log(p[np.arange(30), a]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ppo.categorical_entropy(jnp.asarray(logits)),
                               [-sum(q * np.log(q) for q in row) for row in p], rtol=1e-5,
                               atol=1e-5)
    uniform = ppo.categorical_entropy(jnp.zeros((1, 5)))
    assert float(uniform[0]) == pytest.approx(np.log(5), rel=1e-6)


def test_clipped_surrogate_matches_loop_and_has_no_gradient_where_clipped():
    rng = np.random.default_rng()
    B, eps = 200, 0.2
    ratio = np.exp(rng.normal(size=B) * 0.4)  # ratios on both sides of [0.8, 1.2]
    adv = rng.normal(size=B)
    terms = np.array([min(ratio[i] * adv[i], np.clip(ratio[i], 1 - eps, 1 + eps) * adv[i])
                      for i in range(B)])
    expected = -terms.mean()
    got = ppo.clipped_surrogate(jnp.asarray(ratio), jnp.asarray(adv), eps)
    # the terms have either sign, so their mean can land near 0, where a tolerance relative to
    # the mean alone asks more than float32 gives (about 1 run in 140 failed): the absolute part
    # is relative to the terms' scale (float32's error, measured over 3,000 draws, is under 1e-7 of it)
    assert float(got) == pytest.approx(expected, rel=1e-5, abs=1e-6 * np.abs(terms).mean())
    # the gradient w.r.t. a ratio is -A/B where the unclipped term is the min, 0 where clipping
    # took over (ratio above 1 + eps with A > 0, below 1 - eps with A < 0)
    grad = np.asarray(jax.grad(ppo.clipped_surrogate)(jnp.asarray(ratio), jnp.asarray(adv), eps))
    clipped = ((ratio > 1 + eps) & (adv > 0)) | ((ratio < 1 - eps) & (adv < 0))
    assert clipped.any() and (~clipped).any()
    np.testing.assert_allclose(grad[clipped], 0.0, atol=1e-8)
    np.testing.assert_allclose(grad[~clipped], -adv[~clipped] / B, rtol=1e-5)


def test_clipped_value_loss_matches_loop():
    rng = np.random.default_rng()
    B, eps = 100, 0.2
    v, v_old, g = rng.normal(size=B), rng.normal(size=B), rng.normal(size=B)
    expected = np.mean([
        0.5 * max((v[i] - g[i]) ** 2, (v_old[i] + np.clip(v[i] - v_old[i], -eps, eps) - g[i]) ** 2)
        for i in range(B)])
    got = ppo.clipped_value_loss(jnp.asarray(v), jnp.asarray(v_old), jnp.asarray(g), eps)
    assert float(got) == pytest.approx(expected, rel=1e-5)


def test_ppo_loss_combines_the_pieces():
    rng = np.random.default_rng()
    B, A, eps, vf, ent = 64, 4, 0.2, 0.5, 0.01
    logits, a = rng.normal(size=(B, A)), rng.integers(0, A, size=B)
    old_logp = np_log_softmax(logits)[np.arange(B), a] + rng.normal(size=B) * 0.3
    values, old_values, targets = rng.normal(size=B), rng.normal(size=B), rng.normal(size=B)
    adv = rng.normal(size=B) * 3 + 1
    total, pieces = ppo.ppo_loss(jnp.asarray(logits), jnp.asarray(values), jnp.asarray(a),
                                 jnp.asarray(old_logp), jnp.asarray(old_values), jnp.asarray(adv),
                                 jnp.asarray(targets), eps, vf, ent)
    logp = np_log_softmax(logits)[np.arange(B), a]
    ratio = np.exp(logp - old_logp)
    norm_adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    actor_terms = np.minimum(ratio * norm_adv, np.clip(ratio, 1 - eps, 1 + eps) * norm_adv)
    actor = -actor_terms.mean()
    v_clip = old_values + np.clip(values - old_values, -eps, eps)
    value = 0.5 * np.mean(np.maximum((values - targets) ** 2, (v_clip - targets) ** 2))
    p = np.exp(np_log_softmax(logits))
    entropy = np.mean(-(p * np.log(p)).sum(-1))
    # the normalised advantages have mean 0, so the actor loss can be near 0: as in the surrogate
    # test, the absolute part is relative to the terms' scale (float32's error: under 2e-7 of it)
    assert float(pieces["actor_loss"]) == pytest.approx(
        actor, rel=1e-4, abs=1e-5 * np.abs(actor_terms).mean())
    assert float(pieces["value_loss"]) == pytest.approx(value, rel=1e-5)
    assert float(pieces["entropy"]) == pytest.approx(entropy, rel=1e-5)
    assert float(total) == pytest.approx(actor + vf * value - ent * entropy, rel=1e-4)
    assert float(pieces["approx_kl"]) == pytest.approx(np.mean(ratio - 1 - np.log(ratio)),
                                                       rel=1e-4)
    assert float(pieces["clip_frac"]) == pytest.approx(np.mean(np.abs(ratio - 1) > eps))


def test_lr_schedule_is_purejaxrl_linear_anneal():
    lr = ppo.lr_schedule(5e-3, num_updates=10, grad_steps_per_update=32)
    for count in (0, 1, 31, 32, 100, 319):
        assert float(lr(count)) == pytest.approx(5e-3 * (1 - (count // 32) / 10), rel=1e-6)
    assert float(ppo.lr_schedule(5e-3, 10, 32, anneal=False)(200)) == pytest.approx(5e-3)


# ---------------------------------------------------------------------------------------------
# Network and environment wrapper
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("torso", ["mlp", "conv"])
def test_actor_and_critic_share_no_parameters(torso):
    net = ppo.ActorCritic(3, torso, (32, 16), 8, 3)
    obs = jnp.asarray(np.random.default_rng().integers(0, 2, (5, 10, 10, 4)), jnp.float32)
    params = net.init(jax.random.PRNGKey(0), obs[0])
    logits, value = net.apply(params, obs)
    assert logits.shape == (5, 3) and value.shape == (5,)
    assert set(params["params"]) == {"actor", "actor_head", "critic", "critic_head"}
    assert ("Conv_0" in params["params"]["actor"]) == (torso == "conv")
    # the value does not depend on the actor's parameters, nor the logits on the critic's
    g_value = jax.grad(lambda p: net.apply(p, obs)[1].sum())(params)["params"]
    g_logits = jax.grad(lambda p: net.apply(p, obs)[0][:, 0].sum())(params)["params"]
    for leaf in jax.tree.leaves((g_value["actor"], g_value["actor_head"])):
        assert not np.asarray(leaf).any()
    for leaf in jax.tree.leaves((g_logits["critic"], g_logits["critic_head"])):
        assert not np.asarray(leaf).any()
    # purejaxrl's head init: near-uniform initial policy
    assert float(jnp.abs(logits).max()) < 0.2


@pytest.mark.parametrize("six", [False, True])
def test_vec_env_termination_and_time_limit(six):
    check_vec_env_counter(ppo.VecEnv, six)


def test_vec_env_on_minatar_games():
    check_vec_env_minatar(ppo.VecEnv)


# ---------------------------------------------------------------------------------------------
# Config and errors
# ---------------------------------------------------------------------------------------------


def test_default_config_is_purejaxrl_minatar_preset():
    config = compose(config_name="ppo_minatar")
    alg = config["alg"]
    assert config["env"] == "Breakout-MinAtar" and config["wandb"]["mode"] == "disabled"
    assert alg["total_timesteps"] == 10_000_000 and isinstance(alg["total_timesteps"], int)
    assert (alg["num_envs"], alg["num_steps"], alg["num_epochs"], alg["num_minibatches"]) == (
        64, 128, 4, 8)
    assert (alg["torso"], alg["hidden"]) == ("mlp", [64, 64])
    assert (alg["lr"], alg["anneal_lr"], alg["max_grad_norm"]) == (5e-3, True, 0.5)
    assert (alg["gamma"], alg["gae_lambda"], alg["clip_eps"]) == (0.99, 0.95, 0.2)
    assert (alg["ent_coef"], alg["vf_coef"]) == (0.01, 0.5)
    assert alg["truncation"] == "bootstrap" and alg["eval_policy"] == "sample"
    assert alg["num_eval_envs"] == 128
    over = compose(config_name="ppo_minatar", overrides=["env=Freeway-MinAtar", "alg.lr=1e-3"])
    assert over["env"] == "Freeway-MinAtar" and over["alg"]["lr"] == 1e-3
    assert ppo.GAMES == pqn.GAMES


@pytest.mark.parametrize("override, fragment", [
    (["alg.num_minibatches=3"], "not divisible by alg.num_minibatches"),
    (["alg.total_timesteps=16"], "smaller than one update"),
    (["alg.num_envs=0"], "alg.num_envs must be a positive"),
    (["alg.num_steps=-4"], "alg.num_steps must be a positive"),
    (["alg.clip_eps=0"], "alg.clip_eps must be a positive"),
    (["alg.hidden=[16,0]"], "alg.hidden must be a list of positive"),
    (["alg.hidden=16"], "alg.hidden must be a list of positive"),
    (["num_seeds=0"], "num_seeds must be a positive"),
    (["num_evals=0"], "num_evals must be a positive"),
    (["alg.torso=resnet"], "alg.torso must be"),
    (["alg.eval_policy=mode"], "alg.eval_policy must be"),
    (["alg.truncation=ignore"], "alg.truncation must be"),
])
def test_bad_settings_fail_in_one_sentence(override, fragment):
    with pytest.raises(ppo.ConfigError, match=fragment) as err:
        ppo.make_train(config_of("alg.total_timesteps=1024", *override))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_unknown_env_lists_valid_names():
    config = config_of("alg.total_timesteps=1024")
    config["env"] = "Pong-MinAtar"
    with pytest.raises(ppo.ConfigError) as err:
        ppo.make_train(config)
    message = str(err.value)
    assert message.startswith("Unknown env 'Pong-MinAtar'; valid names are: ")
    assert all(game in message for game in ppo.GAMES) and message.count(". ") == 0


def test_command_line_reports_config_errors_in_one_line(tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "purejaxql" / "ppo_minatar.py"), "alg.num_minibatches=7",
         f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert result.stderr.strip().splitlines()[-1].startswith(
        "alg.num_envs * alg.num_steps = 8192 is not divisible by alg.num_minibatches = 7")
    assert "Traceback" not in result.stderr


def test_wandb_is_optional(tmp_path):
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed")
    except ImportError:
        pass
    with pytest.raises(ppo.ConfigError, match="wandb is not installed"):
        ppo.run(config_of("alg.total_timesteps=1024", "wandb.mode=offline"), tmp_path)


def test_nan_stops_with_the_step_and_quantity_after_saving_metrics(tmp_path):
    config = config_of("alg.total_timesteps=256", "num_evals=4")
    sizes = ppo.schedule_sizes(config)
    assert sizes["updates_per_chunk"] == 2 and sizes["batch"] == 32
    logger = ppo.RunLogger(config, sizes, tmp_path, print_fn=lambda *_: None)
    # episodes never end, so the reward turns NaN at env step 3 of every env: in update 1
    env = (CounterEnv(nan_from=3), CounterParams(100))
    train = ppo.make_train(config, log_fn=logger, env=env)
    with pytest.raises(Exception, match=r"Training diverged: the PPO loss became NaN/Inf by update "
                                        r"2 \(env step 64\)"):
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
    config = config_of("alg.total_timesteps=192", "num_evals=3", "num_seeds=2")
    return jax.jit(ppo.make_train(config))


def test_a_few_updates_give_finite_metrics_of_the_right_shape(tiny_train):
    ts, metrics = tiny_train(0)
    for key in ("total_loss", "actor_loss", "value_loss", "entropy", "approx_kl", "clip_frac",
                "eval_return", "lr"):
        assert metrics[key].shape == (3, 2), key
        assert np.isfinite(np.asarray(metrics[key])).all(), key
    np.testing.assert_array_equal(ts.update, [6, 6])
    actor = ts.params["params"]["actor"]["Dense_0"]["kernel"]
    assert actor.shape == (2, 400, 16)  # seeds, flattened 10x10x4 Breakout image, 16 units
    assert ts.params["params"]["actor_head"]["kernel"].shape == (2, 16, 3)  # 3 Breakout actions
    assert not np.array_equal(actor[0], actor[1])  # each seed has its own network
    assert ts.env_state.obs.shape == (2, 8, 10, 10, 4)
    # entropy starts near log(3) (near-uniform initial policy); lr after updates 2, 4, 6 of 6
    assert float(np.asarray(metrics["entropy"])[0].min()) > 0.9 * np.log(3)
    np.testing.assert_allclose(np.asarray(metrics["lr"])[:, 1],
                               [5e-3 * (1 - u / 6) for u in (2, 4, 6)], rtol=1e-5, atol=1e-9)


def test_several_seeds_of_the_preset_network_train_on_cpu_without_deadlock():
    """vmapping the orthogonal init over seeds gives one batched QR, which jaxlib's CPU backend
    deadlocked on (2 cores, the preset's 2 x 64 network, 2 seeds: every run hung with all
    threads asleep); the script draws each seed's parameters in turn. Run in a subprocess so a
    regression fails on the timeout instead of hanging the suite."""
    code = (
        "import sys, jax; sys.path.insert(0, 'tests'); from conftest import compose; "
        "from purejaxql import ppo_minatar as ppo; "
        "c = compose(config_name='ppo_minatar', overrides=['alg.num_envs=8', 'alg.num_steps=4', "
        "'alg.num_minibatches=2', 'alg.num_epochs=1', 'alg.num_eval_envs=4', "
        "'alg.total_timesteps=64', 'num_evals=1', 'num_seeds=2']); "
        "ts, m = jax.block_until_ready(jax.jit(ppo.make_train(c))(0)); "
        "print('shape', m['eval_return'].shape)")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                            text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "shape (1, 2)" in result.stdout


def test_same_seed_reproduces_identical_metrics(tiny_train):
    ta, ma = tiny_train(3)
    tb, mb = tiny_train(3)
    for key in ma:
        np.testing.assert_array_equal(np.asarray(ma[key]), np.asarray(mb[key]))
    for a, b in zip(jax.tree.leaves(ta.params), jax.tree.leaves(tb.params)):
        np.testing.assert_array_equal(a, b)
    _, mc = tiny_train(4)
    assert not np.array_equal(np.asarray(ma["total_loss"]), np.asarray(mc["total_loss"]))
    # seed i of a vmapped run is the run labelled seed + i: train(3)'s second seed is train(4)'s first
    for key in ma:
        np.testing.assert_allclose(np.asarray(ma[key])[:, 1], np.asarray(mc[key])[:, 0],
                                   rtol=1e-5, atol=1e-6, err_msg=key)


LEARN = ["alg.num_envs=64", "alg.num_steps=32", "alg.num_eval_envs=32",
         "alg.total_timesteps=200000", "num_evals=1"]


def test_learns_breakout_far_better_than_random():
    random_return = random_policy_return()
    config = compose(config_name="ppo_minatar", overrides=LEARN)
    _, metrics = jax.jit(ppo.make_train(config))(0)
    learned = float(np.asarray(metrics["eval_return"])[-1, 0])
    assert random_return < 1.5
    # measured on 2 CPU cores: random 0.2-0.5; learned 8.3, 6.7, 6.5, 6.4 after 200k steps
    # (seeds 0-3, vmapped in one run), with the preset's hyperparameters and 32-step rollouts
    assert learned > 4 * random_return + 2.0, (learned, random_return)


def test_run_writes_the_run_directory_in_the_shared_format(tmp_path):
    config = config_of("alg.total_timesteps=64", "num_evals=2", "num_seeds=2", "seed=5",
                       "alg.torso=conv", "alg.conv_filters=4", "alg.eval_policy=greedy")
    run_dir = tmp_path / "some" / "where"
    summary = ppo.run(config, run_dir)
    assert {p.name for p in run_dir.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                                  "params_seed5.safetensors",
                                                  "params_seed6.safetensors"}
    rows = (run_dir / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2  # header + (2 evals x 2 seeds)
    header = rows[0].split(",")
    assert header == ppo.METRIC_FIELDS
    # the columns compare.py reads come first, named and ordered as in pqn_minatar.py
    assert header[:7] == pqn.METRIC_FIELDS[:7] and header[-1] == "lr"
    assert [r.split(",")[0] for r in rows[1:]] == ["5", "6", "5", "6"]
    saved = json.loads((run_dir / "summary.json").read_text())
    assert set(saved) == PQN_SUMMARY_KEYS | {"algorithm"} and saved["algorithm"] == "ppo_minatar"
    assert saved["env_steps"] == 64 and saved["seeds"] == [5, 6]
    assert len(saved["final_eval_return"]) == 2 and np.isfinite(saved["final_eval_std"])
    assert saved["steps_per_second"] > 0 and saved["backend"] == jax.default_backend()
    assert summary == saved
    import yaml

    assert yaml.safe_load((run_dir / "config.yaml").read_text()) == config
    from safetensors.numpy import load_file

    tensors = load_file(str(run_dir / "params_seed6.safetensors"))
    assert tensors["ac/actor/Conv_0/kernel"].shape == (3, 3, 4, 4)
    assert tensors["ac/critic_head/kernel"].shape == (16, 1)
    assert tensors["ac/actor_head/kernel"].shape == (16, 3)
    # compare.py reads it, as its own algorithm, next to a PQN run directory of the same task
    pqn_dir = tmp_path / "pqn_minatar" / "Breakout-MinAtar"
    pqn_dir.mkdir(parents=True)
    (pqn_dir / "metrics.csv").write_text(
        ",".join(pqn.METRIC_FIELDS) + "\n" + "0,1,64,1.0,3.0,1.0,4,0.1,0.2,0.2,0.5,0.001\n")
    (pqn_dir / "config.yaml").write_text("env: Breakout-MinAtar\n")
    runs = {r["algorithm"]: r for r in compare.load_runs([tmp_path])}
    assert set(runs) == {"ppo_minatar", "pqn_minatar"}
    assert runs["ppo_minatar"]["task"] == "Breakout-MinAtar"
    assert runs["ppo_minatar"]["domain"] == "minatar"
    report = compare.write_report(list(runs.values()), tmp_path / "report").read_text()
    assert "| Breakout-MinAtar | ppo_minatar |" in report
    assert "| Breakout-MinAtar | pqn_minatar |" in report
