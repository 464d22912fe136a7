"""Tests of purejaxql/pqn_playground.py: pieces against slow NumPy references, config and error
handling, and learning end to end."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, compose
from references import random_episode_ends, reference_targets
from envs import (CounterEnv, DictPointMass, GymnaxPendulum, NaNRewardEnv,
                  pole_mass_randomizer, check_randomised_model_keys, check_randomised_rollout)

from purejaxql import pqn_playground as pqn

# ---------------------------------------------------------------------------------------------
# Q(lambda) targets against a NumPy loop
# ---------------------------------------------------------------------------------------------


def test_q_lambda_targets_match_numpy_reference():
    rng = np.random.default_rng()
    T, N, gamma, lam = 9, 12, 0.97, 0.8
    for _ in range(3):
        rewards, values = rng.normal(size=(T, N)), rng.normal(size=(T, N))
        term, trunc = random_episode_ends(rng, T, N)
        done = term | trunc
        got = pqn.q_lambda_targets(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(term),
                                   jnp.asarray(done), gamma, lam)
        np.testing.assert_allclose(got, reference_targets(rewards, values, term, done, gamma, lam),
                                   rtol=1e-5, atol=1e-5)
        # treating truncation as terminal is the same recursion with term := done
        got = pqn.q_lambda_targets(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(done),
                                   jnp.asarray(done), gamma, lam)
        np.testing.assert_allclose(got, reference_targets(rewards, values, done, done, gamma, lam),
                                   rtol=1e-5, atol=1e-5)


def test_target_two_before_the_end_uses_the_value_of_its_own_next_state():
    """The upstream defect: target T-2 bootstrapped from V(s_T) instead of V(s_{T-1})."""
    rewards, values = jnp.zeros((2, 1)), jnp.array([[1.0], [100.0]])
    no = jnp.zeros((2, 1), bool)
    g = pqn.q_lambda_targets(rewards, values, no, no, 1.0, 0.5)
    assert float(g[1, 0]) == pytest.approx(100.0)
    assert float(g[0, 0]) == pytest.approx(0.5 * 1.0 + 0.5 * 100.0)


@pytest.mark.parametrize("bootstrap", ["greedy", "executed"])
def test_targets_with_both_bootstrap_choices(bootstrap):
    """Full target pipeline with a random linear critic and policy against a per-step loop."""
    rng = np.random.default_rng()
    T, N, D, A, gamma, lam = 7, 6, 3, 2, 0.99, 0.7
    W, M = rng.normal(size=D + A), rng.normal(size=(A, D))
    q = lambda s, a: np.concatenate([s, a], -1) @ W  # noqa: E731
    pi = lambda s: np.tanh(s @ M.T)  # noqa: E731
    next_obs, actions, fresh = (rng.normal(size=(T, N, D)), rng.normal(size=(T, N, A)),
                                rng.normal(size=(T, N, A)))
    rewards = rng.normal(size=(T, N))
    term, trunc = random_episode_ends(rng, T, N)
    done = term | trunc

    values = np.zeros((T, N))
    for t in range(T):
        for n in range(N):
            if bootstrap == "greedy":
                a = pi(next_obs[t, n])
            elif done[t, n] or t == T - 1:
                a = fresh[t, n]
            else:
                a = actions[t + 1, n]
            values[t, n] = q(next_obs[t, n], a)
    expected = reference_targets(rewards, values, term, done, gamma, lam)

    if bootstrap == "greedy":
        boot = jnp.tanh(jnp.asarray(next_obs) @ M.T)
    else:
        boot = pqn.executed_next_actions(jnp.asarray(actions), jnp.asarray(fresh), jnp.asarray(done))
    v = jnp.concatenate([jnp.asarray(next_obs), boot], -1) @ W
    got = pqn.q_lambda_targets(jnp.asarray(rewards), v, jnp.asarray(term), jnp.asarray(done), gamma, lam)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Penalty, noise schedule, normaliser
# ---------------------------------------------------------------------------------------------


def test_action_penalty_matches_formula():
    rng = np.random.default_rng()
    a, ref = rng.uniform(-2, 2, size=(50, 4)), rng.uniform(-2, 2, size=(50, 4))
    tau, scale = 0.15, 2.0
    expected = np.zeros(50)
    for i in range(50):
        for j in range(4):
            expected[i] += max(0.0, abs(a[i, j] - ref[i, j]) / scale - tau) ** 2 / 4
    np.testing.assert_allclose(pqn.action_penalty(a, ref, tau, scale), expected, rtol=1e-5)
    assert float(pqn.action_penalty(ref + 0.1, ref, 0.15).max()) == 0.0  # inside the threshold


def test_noise_schedule_decays_linearly_then_stays():
    start, end, frac = 1.0, 0.15, 0.5
    for p in np.linspace(0, 1, 11):
        expected = start + (end - start) * min(p / frac, 1.0)
        assert float(pqn.noise_std(p, start, end, frac)) == pytest.approx(expected, abs=1e-6)


def test_running_normaliser_matches_numpy():
    rng = np.random.default_rng()
    chunks = [rng.normal(3.0, 2.0, size=(int(rng.integers(5, 40)), 7, 3)) for _ in range(6)]
    stats = pqn.init_stats((3,))
    for c in chunks:
        stats = pqn.update_stats(stats, jnp.asarray(c))
    data = np.concatenate([c.reshape(-1, 3) for c in chunks])
    np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(stats.var, data.var(0), rtol=1e-3)
    x = rng.normal(size=(10, 3))
    np.testing.assert_allclose(pqn.normalize(stats, jnp.asarray(x)),
                               np.clip((x - stats.mean) / np.sqrt(stats.var + 1e-8), -10, 10),
                               rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Environment wrapper: auto-reset keeps the true final observation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("full_reset", [False, True])
def test_vec_env_time_limit_and_termination(full_reset):
    venv = pqn.VecEnv(CounterEnv(terminate_at=3), num_envs=2, episode_length=5, full_reset=full_reset)
    state = venv.reset(jax.random.PRNGKey(0))
    uid0 = np.asarray(venv.obs(state)["actor"][:, 1])
    seen = []
    for _ in range(7):
        state, out = venv.step(state, jnp.zeros((2, 2)))
        seen.append(out)
    # t=3: terminated (counter env ends at 3), final obs kept, next obs is a reset one
    assert [bool(o.terminated[0]) for o in seen] == [False, False, True, False, False, True, False]
    assert not any(bool(o.truncated[0]) for o in seen)
    assert float(seen[2].next_obs["actor"][0, 0]) == 3.0 and float(seen[2].obs["actor"][0, 0]) == 0.0
    assert float(seen[2].episode_return[0]) == 1 + 2 + 3
    uid_after = float(seen[2].obs["actor"][0, 1])
    assert (uid_after != uid0[0]) if full_reset else (uid_after == uid0[0])

    venv = pqn.VecEnv(CounterEnv(), num_envs=2, episode_length=4, full_reset=full_reset)
    state = venv.reset(jax.random.PRNGKey(1))
    outs = []
    for _ in range(5):
        state, out = venv.step(state, jnp.zeros((2, 2)))
        outs.append(out)
    assert [bool(o.truncated[1]) for o in outs] == [False, False, False, True, False]
    assert not any(bool(o.terminated[1]) for o in outs)
    assert float(outs[3].next_obs["actor"][1, 0]) == 4.0  # true final observation, not the reset
    assert float(outs[3].obs["actor"][1, 0]) == 0.0


def test_dict_observations_feed_actor_state_and_critic_privileged_state(small_config):
    config = small_config("env=CheetahRun", "alg.total_timesteps=512", "num_evals=1")
    train = pqn.make_train(config, env=DictPointMass(), episode_length=DictPointMass.episode_length)
    ts, metrics = jax.jit(train)(0)
    assert set(ts.obs_stats) == {"actor", "critic"}
    assert ts.obs_stats["actor"].mean.shape == (1, 2) and ts.obs_stats["critic"].mean.shape == (1, 4)
    first_actor = ts.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"]
    first_critic = ts.critic_params["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]
    assert first_actor.shape[-2] == 2  # actor input: state
    assert first_critic.shape[-2] == 4 + 2  # critic input: privileged_state + action
    assert first_critic.shape[1] == config["alg"]["num_critics"]
    assert np.all(np.isfinite(np.asarray(metrics["critic_loss"])))


def test_randomised_models_are_each_seeds_own_and_do_not_reuse_the_training_keys(small_config, monkeypatch):
    """make_train's randomised training envs: every env of every seed has its own model key, seed
    i's are those of the run labelled seed+i, and none is a key the seeds train from (they once
    were; and all seeds of a run once shared one set of models, keyed by the base seed)."""
    check_randomised_model_keys(pqn, small_config, monkeypatch)


def test_domain_randomisation_steps_the_models_drawn_from_the_reset_model_key():
    """Playground's DR wrapper, fed a toy randomiser (pole mass) on a DM Control task: the same
    start states and actions give the same states under the same model key, other states under
    another one (so the step uses the models of the keys in the EnvState)."""
    check_randomised_rollout(pqn)


# ---------------------------------------------------------------------------------------------
# Config and errors
# ---------------------------------------------------------------------------------------------


def test_every_playground_task_has_a_config_with_its_domain_preset():
    domains = pqn.playground_domains()
    files = {p.stem for p in (ROOT / "config" / "playground" / "env").glob("*.yaml")}
    assert files == set(domains) and len(domains) == 54
    for name, preset in [("CheetahRun", "dm_control"), ("Go1JoystickFlatTerrain", "locomotion"),
                         ("PandaPickCube", "manipulation")]:
        config = compose(overrides=[f"env={name}"])
        expected = compose(overrides=[f"env={name}", f"alg={preset}"])
        assert config["env"]["name"] == name
        assert config["alg"]["num_envs"] == {"dm_control": 1024}.get(preset, 4096)
        per_task = {"gamma", "lam"} if name == "PandaPickCube" else set()  # published overrides
        assert {k: v for k, v in config["alg"].items() if k not in per_task} == \
            {k: v for k, v in expected["alg"].items() if k not in per_task}
    assert compose(overrides=["env=PandaPickCube"])["alg"]["gamma"] == 0.95
    assert compose(overrides=["env=Op3Joystick"])["alg"]["gamma"] == 0.97
    assert compose(overrides=["env=Go1JoystickFlatTerrain"])["alg"]["gamma"] == 0.95
    assert compose(overrides=["env=CheetahRun", "alg.lr_start=3e-4"])["alg"]["lr_start"] == 3e-4


@pytest.mark.parametrize("override, fragment", [
    (["alg.num_minibatches=3"], "not divisible by alg.num_minibatches"),
    (["alg.total_timesteps=100"], "smaller than one update"),
    (["alg.num_envs=0"], "alg.num_envs must be a positive"),
    (["alg.num_steps=-4"], "alg.num_steps must be a positive"),
    (["num_seeds=0"], "num_seeds must be a positive"),
    (["alg.bootstrap=max"], "alg.bootstrap must be"),
])
def test_bad_sizes_fail_in_one_sentence(small_config, override, fragment):
    with pytest.raises(pqn.ConfigError, match=fragment) as err:
        pqn.make_train(small_config(*override), env=CounterEnv(), episode_length=10)
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_unknown_env_lists_valid_names(small_config):
    config = small_config("alg.total_timesteps=1024")
    config["env"]["name"] = "CheetahRunn"
    with pytest.raises(pqn.ConfigError, match="Unknown env 'CheetahRunn'; valid names are: .*CheetahRun"):
        pqn.make_train(config)


def test_missing_menagerie_says_how_to_provide_it(small_config, tmp_path, monkeypatch):
    from mujoco_playground._src import mjx_env

    monkeypatch.setattr(mjx_env, "MENAGERIE_PATH", tmp_path / "nowhere")
    monkeypatch.setattr(mjx_env, "ensure_menagerie_exists",
                        lambda: pytest.fail("Playground tried to download menagerie"))
    config = small_config("env=Go1JoystickFlatTerrain", "alg.total_timesteps=1024")
    with pytest.raises(pqn.ConfigError, match="needs the mujoco_menagerie .* env.menagerie_path="):
        pqn.make_train(config)
    config["env"]["menagerie_path"] = str(tmp_path / "also_missing")
    with pytest.raises(pqn.ConfigError, match="also_missing"):
        pqn.make_train(config)


def test_wandb_is_optional(small_config, tmp_path):
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed")
    except ImportError:
        pass
    config = small_config("env=CartpoleBalance", "alg.total_timesteps=1024", "wandb.mode=offline")
    with pytest.raises(pqn.ConfigError, match="wandb is not installed"):
        pqn.run(config, tmp_path)


def test_nan_stops_with_the_step_and_quantity_after_saving_metrics(small_config, tmp_path):
    config = small_config("alg.total_timesteps=2048", "num_evals=4")
    sizes = pqn.schedule_sizes(config)
    logger = pqn.RunLogger(config, sizes, tmp_path, print_fn=lambda *_: None)
    train = pqn.make_train(config, env=NaNRewardEnv(nan_from=3), episode_length=10, log_fn=logger)
    with pytest.raises(Exception, match=r"Training diverged: the critic loss became NaN/Inf by update 4 "
                                        r"\(env step 512\)"):
        jax.block_until_ready(jax.jit(train)(0))
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("seed,update,env_steps") and len(lines) == 2


# ---------------------------------------------------------------------------------------------
# End to end: learning, reproducibility, a real DM Control task, the run directory
# ---------------------------------------------------------------------------------------------

PENDULUM = ["alg.num_envs=64", "alg.num_steps=16", "alg.num_minibatches=8", "alg.num_epochs=4",
            "alg.actor_hidden=[64,64]", "alg.critic_hidden=[128,128]", "alg.num_eval_envs=32",
            "alg.lr_start=1e-3", "alg.lr_end=1e-4", "alg.gamma=0.95", "alg.normalize_reward=true",
            "num_evals=4"]


def pendulum_returns(overrides, seed=0):
    config = compose(overrides=PENDULUM + overrides)
    env = GymnaxPendulum()
    ts, metrics = jax.jit(pqn.make_train(config, env=env, episode_length=env.episode_length))(
        seed)
    return np.asarray(metrics["eval_return"])[:, 0], metrics


def random_policy_return(env, episodes=64):
    rng = jax.random.PRNGKey(123)
    venv = pqn.VecEnv(env, episodes, env.episode_length)
    state = venv.reset(rng)

    def step(carry, key):
        state, ret = carry
        state, out = venv.step(state, jax.random.uniform(key, (episodes, env.action_size), minval=-1, maxval=1))
        return (state, ret + out.reward), None

    (_, ret), _ = jax.lax.scan(step, (state, jnp.zeros(episodes)), jax.random.split(rng, env.episode_length))
    return float(ret.mean())


def test_learns_pendulum_far_better_than_random():
    random_return = random_policy_return(GymnaxPendulum())
    returns, _ = pendulum_returns(["alg.total_timesteps=200000"])
    assert random_return < -1000
    # a clear margin: better than random by over half of the gap to the best possible (0)
    assert returns[-1] > 0.5 * random_return, (returns, random_return)


def test_same_seed_reproduces_identical_metrics():
    config = compose(overrides=PENDULUM + ["alg.total_timesteps=8192"])
    env = GymnaxPendulum()
    # one compiled program, run three times: reproducibility must not rest on recompiling
    train = jax.jit(pqn.make_train(config, env=env, episode_length=env.episode_length))
    _, ma = train(3)
    _, mb = train(3)
    for key in ma:
        np.testing.assert_array_equal(np.asarray(ma[key]), np.asarray(mb[key]))
    _, mc = train(4)
    assert not np.array_equal(np.asarray(ma["eval_return"]), np.asarray(mc["eval_return"]))


def test_seed_i_of_a_vmapped_run_starts_as_the_single_run_labelled_seed_plus_i():
    env = GymnaxPendulum()

    def init(seed, num_seeds):
        config = compose(overrides=PENDULUM + [f"num_seeds={num_seeds}"])
        return jax.jit(pqn.make_trainer(config, env=env, episode_length=env.episode_length).init)(seed)

    pair, single = init(0, 2), init(1, 1)
    for a, b in zip(jax.tree.leaves(pair), jax.tree.leaves(single)):
        np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(b)[0])
    np.testing.assert_array_equal(jax.random.key_data(pqn.seed_keys(5, 3)),
                                  jax.random.key_data(jax.vmap(jax.random.PRNGKey)(np.arange(5, 8))))


@pytest.mark.slow
def test_dm_control_cartpole_run_writes_the_run_directory(small_config, tmp_path, monkeypatch):
    """CartpoleBalance trained end to end, with a toy domain randomiser (pole mass) standing in
    for the task's, so that training with randomised models runs too."""
    config = small_config("env=CartpoleBalance", "env.impl=jax", "alg.total_timesteps=512",
                          "num_evals=2", "num_seeds=2")
    config["alg"]["total_timesteps"] = int(config["alg"]["total_timesteps"])
    load = pqn.load_playground
    monkeypatch.setattr(pqn, "load_playground", lambda *a: load(*a)[:2] + (pole_mass_randomizer,))
    summary = pqn.run(config, tmp_path)
    assert {p.name for p in tmp_path.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                                   "params_seed0.safetensors", "params_seed1.safetensors"}
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2  # header + (2 evals x 2 seeds)
    assert json.loads((tmp_path / "summary.json").read_text())["env_steps"] == 512
    assert all(np.isfinite(summary["final_eval_return"]))
    from safetensors.numpy import load_file

    tensors = load_file(str(tmp_path / "params_seed1.safetensors"))
    assert any(k.startswith("actor/") for k in tensors) and "obs_norm/actor/mean" in tensors
    assert tensors["obs_norm/actor/mean"].shape == (5,)  # CartpoleBalance observation size


DM_CONTROL = sorted(n for n, d in pqn.playground_domains().items() if d == "dm_control")


@pytest.mark.all_tasks
@pytest.mark.parametrize("task", DM_CONTROL)
def test_every_dm_control_task_loads_and_trains(task):
    """Two updates of each of the 25 DM Control tasks (impl jax). About 30 s per task on CPU,
    so deselected by default: run with `pytest -m all_tasks`."""
    config = compose(overrides=[f"env={task}", "env.impl=jax", "alg.num_envs=4", "alg.num_steps=4",
                                "alg.num_minibatches=2", "alg.num_epochs=1", "alg.total_timesteps=32",
                                "alg.actor_hidden=[16]", "alg.critic_hidden=[16]",
                                "alg.num_eval_envs=2", "num_evals=1"])
    ts, metrics = jax.jit(pqn.make_train(config))(0)
    for key in ("critic_loss", "actor_loss", "eval_return"):
        assert np.isfinite(np.asarray(metrics[key])).all(), key
    assert int(ts.update[0]) == 2


@pytest.mark.parametrize("precision", ["highest", "default"])
def test_make_train_applies_the_configs_matmul_precision_wherever_it_is_traced(precision):
    # a notebook's jax.jit(make_train(config)) must not depend on the global precision that only
    # run() sets (at 'default' NVIDIA GPUs may use TF32 for float32 matmuls)
    config = compose(overrides=PENDULUM + ["alg.total_timesteps=2048", f"matmul_precision={precision}"])
    env = GymnaxPendulum()
    # traced under the opposite global precision: the config's must win either way
    with jax.default_matmul_precision("default" if precision == "highest" else "highest"):
        text = jax.jit(pqn.make_train(config, env=env, episode_length=env.episode_length)).lower(0).as_text()
    dots = [line for line in text.splitlines() if "dot_general" in line]
    assert dots and all(f"precision = [{precision.upper()}, {precision.upper()}]" in d
                        for d in dots), dots[:3]
