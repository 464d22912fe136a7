"""Tests of purejaxql/td3_playground.py: TD3 targets, smoothing and Polyak averaging against slow
NumPy references, the replay buffer as the script uses it, config and error handling, learning
on gymnax Pendulum, and a real DM Control run read back by purejaxql.compare."""

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from envs import (CounterEnv, DictPointMass, GymnaxPendulum, NaNRewardEnv,
                  pole_mass_randomizer, check_randomised_model_keys, check_randomised_rollout)

from purejaxql import compare
from purejaxql import td3_playground as td3


def compose(overrides=()):
    """td3_playground's Hydra config composed as its command line does, as a plain dict (the
    shared task files come through the search path the config declares)."""
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(td3.CONFIG_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name="td3_playground", overrides=list(overrides))
    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("hydra", None)
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


SMALL = ["alg.num_envs=8", "alg.batch_size=64", "alg.buffer_size=64", "alg.num_updates=2",
         "alg.actor_hidden=[32,32]", "alg.critic_hidden=[64,64]", "alg.num_eval_envs=4",
         "alg.learning_starts=3"]


def small(*overrides):
    return compose(SMALL + list(overrides))


# ---------------------------------------------------------------------------------------------
# TD3 targets against a NumPy loop
# ---------------------------------------------------------------------------------------------


def random_sequences(rng, B, n, p=0.2):
    """Terminated/truncated flags [B, n] with every kind of episode end at the start, middle
    and end of a sequence, plus random ones."""
    term = rng.random((B, n)) < p
    trunc = (rng.random((B, n)) < p) & ~term
    term[:8], trunc[:8] = False, False
    term[0, 0] = True
    trunc[1, 0] = True
    term[2, -1] = True
    trunc[3, -1] = True
    trunc[4, n // 2] = True
    term[4, -1] = True  # after a truncation: belongs to the next episode, must be ignored
    term[5, n // 2] = True
    trunc[5, -1] = True
    return term, trunc  # rows 6, 7: no episode end


def reference_td3_targets(rewards, term, trunc, next_obs, noise, pi, qs, gamma, policy_noise,
                          noise_clip, low, high, scale, clipped, truncation):
    B, n = rewards.shape
    out = np.zeros(B)
    for b in range(B):
        ret = 0.0
        for j in range(n):
            ret += gamma**j * rewards[b, j]
            m = j
            if term[b, j] or trunc[b, j]:
                break
        terminal = term[b, m] or (truncation == "terminal" and trunc[b, m])
        s = next_obs[b, m]
        eps = np.clip(policy_noise * noise[b], -noise_clip, noise_clip) * scale
        a = np.clip(pi(s) + eps, low, high)
        values = [q(s, a) for q in qs]
        v = min(values) if clipped else np.mean(values)
        out[b] = ret + gamma ** (m + 1) * (0.0 if terminal else v)
    return out


@pytest.mark.parametrize("n", [1, 3, 5])
def test_td3_targets_match_numpy_reference(n):
    """n-step return cut at the first episode end, bootstrap from that step's true next state,
    terminations vs truncations, target smoothing noise, min (or mean) of two linear critics."""
    rng = np.random.default_rng()
    B, D, A, gamma = 40, 3, 2, 0.97
    low, high = -2.0, 2.0
    scale = (high - low) / 2
    Ws, M = [rng.normal(size=D + A) for _ in range(2)], rng.normal(size=(A, D))
    pi = lambda s: high * np.tanh(s @ M.T)  # noqa: E731
    qs = [lambda s, a, W=W: np.concatenate([s, a], -1) @ W for W in Ws]
    obs, next_obs = rng.normal(size=(B, n, D)), rng.normal(size=(B, n, D))
    actions, rewards = rng.uniform(low, high, size=(B, n, A)), rng.normal(size=(B, n))
    noise = 3.0 * rng.normal(size=(B, A))  # large, so that the noise clip matters
    term, trunc = random_sequences(rng, B, n)
    seq = td3.Transition({"actor": jnp.asarray(obs)}, jnp.asarray(actions), jnp.asarray(rewards),
                         jnp.asarray(term), jnp.asarray(trunc), {"actor": jnp.asarray(next_obs)})
    target_policy = lambda o: high * jnp.tanh(o["actor"] @ jnp.asarray(M.T))  # noqa: E731
    target_q = lambda o, a: jnp.stack(  # noqa: E731
        [jnp.concatenate([o["actor"], a], -1) @ jnp.asarray(W) for W in Ws])
    for clipped in (True, False):
        for truncation in ("bootstrap", "terminal"):
            got_obs, got_action, got = td3.td3_targets(
                seq, jnp.asarray(noise), target_policy, target_q, gamma, 0.2, 0.5, low, high,
                scale, clipped, truncation)
            expected = reference_td3_targets(rewards, term, trunc, next_obs, noise, pi, qs, gamma,
                                             0.2, 0.5, low, high, scale, clipped, truncation)
            np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(got_obs["actor"], obs[:, 0], rtol=1e-6)
            np.testing.assert_allclose(got_action, actions[:, 0], rtol=1e-6)


def test_nstep_transition_on_a_hand_made_sequence():
    r = jnp.array([[1.0, 2.0, 4.0], [1.0, 2.0, 4.0], [1.0, 2.0, 4.0]])
    term = jnp.array([[False, False, False], [False, True, False], [False, False, False]])
    trunc = jnp.array([[False, False, False], [False, False, False], [True, False, True]])
    next_obs = {"actor": jnp.arange(9.0).reshape(3, 3, 1)}
    seq = td3.Transition({"actor": jnp.zeros((3, 3, 1))}, jnp.zeros((3, 3, 1)), r, term, trunc,
                         next_obs)
    _, _, ret, disc, terminal, nxt = td3.nstep_transition(seq, 0.5)
    np.testing.assert_allclose(ret, [1 + 1 + 1, 1 + 1, 1])  # gamma^j r_j up to the first end
    np.testing.assert_allclose(disc, [0.125, 0.25, 0.5])
    np.testing.assert_array_equal(terminal, [False, True, False])  # truncation bootstraps
    np.testing.assert_array_equal(nxt["actor"][:, 0], [2.0, 4.0, 6.0])
    _, _, _, _, terminal, _ = td3.nstep_transition(seq, 0.5, truncation="terminal")
    np.testing.assert_array_equal(terminal, [False, True, True])


def test_smoothing_noise_is_clipped_before_the_action():
    det = jnp.array([[0.0, 0.9, -0.2]])
    noise = jnp.array([[10.0, 1.0, -0.5]])  # sigma 0.2: 2.0 -> clip 0.5; 0.2; -0.1
    got = td3.smoothed_action(det, noise, 0.2, 0.5, -1.0, 1.0)
    np.testing.assert_allclose(got, [[0.5, 1.0, -0.3]], atol=1e-6)  # 0.9 + 0.2 clipped to 1


def test_polyak_average():
    rng = np.random.default_rng()
    target = {"a": rng.normal(size=(3, 2)), "b": {"c": rng.normal(size=4)}}
    online = {"a": rng.normal(size=(3, 2)), "b": {"c": rng.normal(size=4)}}
    got = td3.polyak(target, online, 0.1)
    np.testing.assert_allclose(got["a"], 0.9 * target["a"] + 0.1 * online["a"], rtol=1e-6)
    np.testing.assert_allclose(got["b"]["c"], 0.9 * target["b"]["c"] + 0.1 * online["b"]["c"],
                               rtol=1e-6)
    np.testing.assert_allclose(td3.polyak(target, online, 1.0)["a"], online["a"])


def test_delayed_polyak_moves_the_target_only_on_actor_steps():
    rng = np.random.default_rng(1)
    target, online = ({"a": rng.normal(size=(3, 2)).astype(np.float32)} for _ in range(2))
    np.testing.assert_allclose(td3.delayed_polyak(target, online, 0.1, True)["a"],
                               0.9 * target["a"] + 0.1 * online["a"], rtol=1e-6)
    np.testing.assert_array_equal(td3.delayed_polyak(target, online, 0.1, False)["a"], target["a"])


def test_clipped_double_q_and_exploration_scales():
    q = jnp.array([[1.0, -2.0], [3.0, -1.0]])
    np.testing.assert_allclose(td3.ensemble_value(q, True), [1.0, -2.0])
    np.testing.assert_allclose(td3.ensemble_value(q, False), [2.0, -1.5])
    s = td3.draw_noise_scales(jax.random.PRNGKey(0), 1000, 0.1, 0.4)
    assert s.shape == (1000, 1) and float(s.min()) >= 0.1 and float(s.max()) <= 0.4
    assert float(s.mean()) == pytest.approx(0.25, abs=0.02)


# ---------------------------------------------------------------------------------------------
# Replay buffer (flashbax) as the script uses it; environment wrapper
# ---------------------------------------------------------------------------------------------


def test_buffer_samples_consecutive_steps_of_one_env_and_never_crosses_the_write_position():
    num_envs, size, n = 3, 7, 3
    buf = td3.make_buffer(num_envs, size, batch_size=512, n_steps=n)
    example = td3.Transition({"actor": jnp.zeros(2)}, jnp.zeros(1), jnp.zeros(()),
                             jnp.zeros((), bool), jnp.zeros((), bool), {"actor": jnp.zeros(2)})
    state = buf.init(example)
    add = jax.jit(buf.add)
    sample = jax.jit(buf.sample)
    for t in range(12):  # env e, step t: obs = [e, t]; wraps around after 7 steps
        obs = jnp.stack([jnp.arange(num_envs, dtype=jnp.float32), jnp.full(num_envs, float(t))], 1)
        item = td3.Transition({"actor": obs}, jnp.zeros((num_envs, 1)), jnp.full(num_envs, float(t)),
                              jnp.zeros(num_envs, bool), jnp.zeros(num_envs, bool), {"actor": obs + 1})
        state = add(state, jax.tree.map(lambda x: x[:, None], item))
        if t + 1 >= n:
            seq = sample(state, jax.random.PRNGKey(t)).experience
            o = np.asarray(seq.obs["actor"])  # [B, n, 2]
            assert (o[:, :, 0] == o[:, :1, 0]).all()  # one env per sequence
            assert (np.diff(o[:, :, 1], axis=1) == 1).all()  # consecutive steps, no wrap-around
            oldest = max(0, t + 1 - size)
            assert o[:, :, 1].min() >= oldest and o[:, :, 1].max() <= t  # only stored steps
            np.testing.assert_array_equal(np.asarray(seq.reward), o[:, :, 1])
    starts = set(o[:, 0, 1].tolist())
    assert starts == set(range(12 - size, 12 - n + 1))  # every valid start gets sampled


def test_vec_env_keeps_the_final_observation_at_time_limits():
    venv = td3.VecEnv(CounterEnv(), num_envs=2, episode_length=4)
    state = venv.reset(jax.random.PRNGKey(1))
    outs = []
    for _ in range(5):
        state, out = venv.step(state, jnp.zeros((2, 2)))
        outs.append(out)
    assert [bool(o.truncated[1]) for o in outs] == [False, False, False, True, False]
    assert float(outs[3].next_obs["actor"][1, 0]) == 4.0 and float(outs[3].obs["actor"][1, 0]) == 0.0
    venv = td3.VecEnv(CounterEnv(terminate_at=2), num_envs=2, episode_length=10)
    state = venv.reset(jax.random.PRNGKey(1))
    state, _ = venv.step(state, jnp.zeros((2, 2)))
    state, out = venv.step(state, jnp.zeros((2, 2)))
    assert bool(out.terminated[0]) and not bool(out.truncated[0])
    assert float(out.episode_return[0]) == 1 + 2


# ---------------------------------------------------------------------------------------------
# Config and errors
# ---------------------------------------------------------------------------------------------


def test_randomised_models_are_each_seeds_own_and_do_not_reuse_the_training_keys(monkeypatch):
    """make_train's randomised training envs: every env of every seed has its own model key, seed
    i's are those of the run labelled seed+i, and none is a key the seeds train from (they once
    were; and all seeds of a run once shared one set of models, keyed by the base seed)."""
    check_randomised_model_keys(td3, small, monkeypatch)


def test_domain_randomisation_steps_the_models_drawn_from_the_reset_model_key():
    """As for pqn_playground: same start states, actions and model key give the same states;
    another model key gives other states."""
    check_randomised_rollout(td3)


def test_every_task_composes_with_the_td3_preset_of_its_domain():
    """The shared task files select this script's presets; their PQN per-task values are the
    only differences (gamma for six tasks, plus an unused lam for the two Panda pick tasks)."""
    import yaml

    domains = td3.playground_domains()
    files = {p.stem for p in (td3.ENV_CONFIG_DIR / "env").glob("*.yaml")}
    assert files == set(domains)
    presets = {d: yaml.safe_load((td3.CONFIG_DIR / "alg" / f"{d}.yaml").read_text())
               for d in ("dm_control", "locomotion", "manipulation")}
    for name, domain in sorted(domains.items()):
        config = compose([f"env={name}"])
        assert config["env"]["name"] == name and config["algorithm"] == "td3_playground"
        preset = presets[domain]
        extra = {k: v for k, v in config["alg"].items() if k not in preset or preset[k] != v}
        assert set(extra) <= {"gamma", "lam"}, (name, extra)
        if "lam" in extra:
            assert name in ("PandaPickCube", "PandaPickCubeOrientation")
    cheetah = compose(["env=CheetahRun"])
    assert cheetah["env"]["impl"] == "warp" and cheetah["alg"]["n_steps"] == 3
    assert cheetah["alg"]["num_envs"] == 1024 and cheetah["alg"]["batch_size"] == 32768
    assert compose(["env=Go1JoystickFlatTerrain"])["alg"]["n_steps"] == 1
    assert compose(["env=CheetahRun", "alg.tau=0.05"])["alg"]["tau"] == 0.05
    assert compose(["env=CheetahRun", "alg=locomotion"])["alg"]["n_steps"] == 1


@pytest.mark.parametrize("override, fragment", [
    (["alg.total_timesteps=4"], "smaller than one step of all"),
    (["alg.total_timesteps=16"], "ends before the first gradient step"),
    (["alg.num_envs=0"], "alg.num_envs must be a positive"),
    (["alg.batch_size=-1"], "alg.batch_size must be a positive"),
    (["alg.n_steps=100"], "longer than the replay buffer"),
    (["alg.learning_starts=-1"], "alg.learning_starts must be a non-negative"),
    (["num_seeds=0"], "num_seeds must be a positive"),
    (["alg.truncation=drop"], "alg.truncation must be"),
    (["alg.compute_dtype=float16"], "alg.compute_dtype must be"),
    (["alg.tau=0"], "alg.tau must lie in"),
    (["alg.std_min=0.5"], "std_min <= std_max"),
    (["alg.noise_clip=-1"], "alg.noise_clip must be non-negative"),
])
def test_bad_settings_fail_in_one_sentence(override, fragment):
    config = small("alg.total_timesteps=1024", *override)
    with pytest.raises(td3.ConfigError, match=fragment) as err:
        td3.make_train(config, env=CounterEnv(), episode_length=10)
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_unknown_env_and_missing_menagerie(tmp_path, monkeypatch):
    from mujoco_playground._src import mjx_env

    config = small("alg.total_timesteps=1024")
    config["env"]["name"] = "CheetahRunn"
    with pytest.raises(td3.ConfigError, match="Unknown env 'CheetahRunn'; valid names are: .*CheetahRun"):
        td3.make_train(config)
    monkeypatch.setattr(mjx_env, "MENAGERIE_PATH", tmp_path / "nowhere")
    monkeypatch.setattr(mjx_env, "ensure_menagerie_exists",
                        lambda: pytest.fail("Playground tried to download menagerie"))
    config = small("env=Go1JoystickFlatTerrain", "alg.total_timesteps=1024")
    with pytest.raises(td3.ConfigError, match="needs the mujoco_menagerie .* env.menagerie_path="):
        td3.make_train(config)


def test_wandb_is_optional(tmp_path):
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed")
    except ImportError:
        pass
    config = small("env=CartpoleBalance", "alg.total_timesteps=1024", "wandb.mode=offline")
    with pytest.raises(td3.ConfigError, match="wandb is not installed"):
        td3.run(config, tmp_path)


# ---------------------------------------------------------------------------------------------
# End to end
# ---------------------------------------------------------------------------------------------


def test_dict_observations_and_nan_stop(tmp_path):
    """Actor sees `state`, critic `privileged_state`, both stored in the buffer; then a NaN
    reward stops training with the update, env step and quantity, after writing the metrics."""
    config = small("alg.total_timesteps=256", "num_evals=2")
    train = td3.make_train(config, env=DictPointMass(), episode_length=DictPointMass.episode_length)
    ts, metrics = jax.jit(train)(0)
    assert set(ts.obs_stats) == {"actor", "critic"} and set(ts.buffer.experience.obs) == {"actor", "critic"}
    first_actor = ts.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"]
    first_critic = ts.critic_params["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]
    assert first_actor.shape[-2] == 2 and first_critic.shape[-2] == 4 + 2
    assert np.isfinite(np.asarray(metrics["critic_loss"])).all()
    assert np.isfinite(np.asarray(metrics["actor_loss"])).all()

    # 4 chunks of 8 iterations; rewards turn NaN at step 20 of each 40-step episode, so in chunk 3
    config = small("alg.total_timesteps=256", "num_evals=4")
    sizes = td3.schedule_sizes(config)
    logger = td3.RunLogger(config, sizes, tmp_path, print_fn=lambda *_: None)
    train = td3.make_train(config, env=NaNRewardEnv(nan_from=20), episode_length=40, log_fn=logger)
    with pytest.raises(Exception, match=r"Training diverged: the critic loss became NaN/Inf by "
                                        r"update 24 \(env step 192\)"):
        jax.block_until_ready(jax.jit(train)(0))
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == ",".join(td3.METRIC_FIELDS) and len(lines) == 1 + 3


def random_policy_return(env, episodes=64):
    rng = jax.random.PRNGKey(123)
    venv = td3.VecEnv(env, episodes, env.episode_length)
    state = venv.reset(rng)

    def step(carry, key):
        state, ret = carry
        action = jax.random.uniform(key, (episodes, env.action_size), minval=-1, maxval=1)
        state, out = venv.step(state, action)
        return (state, ret + out.reward), None

    (_, ret), _ = jax.lax.scan(step, (state, jnp.zeros(episodes)),
                               jax.random.split(rng, env.episode_length))
    return float(ret.mean())


PENDULUM = ["alg.num_envs=16", "alg.batch_size=256", "alg.buffer_size=2000", "alg.num_updates=4",
            "alg.actor_hidden=[64,64]", "alg.critic_hidden=[128,128]", "alg.num_eval_envs=32",
            "alg.total_timesteps=16000", "num_evals=2"]


def test_learns_pendulum_far_better_than_random():
    """The DM Control preset (n-step 3, gamma 0.97, FastTD3's noise) with small sizes."""
    env = GymnaxPendulum()
    random_return = random_policy_return(env)
    train = td3.make_train(compose(PENDULUM), env=env, episode_length=env.episode_length)
    _, metrics = jax.jit(train)(0)
    returns = np.asarray(metrics["eval_return"])[:, 0]
    assert random_return < -1000
    # a clear margin: better than random by over half of the gap to the best possible (0)
    assert returns[-1] > 0.5 * random_return, (returns, random_return)


def test_seed_i_of_a_vmapped_run_is_the_run_labelled_seed_plus_i():
    env = GymnaxPendulum()
    # (with alg.target_actor=true, so that its delayed Polyak target actor runs end to end too)
    config = compose(PENDULUM + ["alg.total_timesteps=2048", "num_evals=2", "num_seeds=2",
                                 "alg.target_actor=true"])
    train = jax.jit(td3.make_train(config, env=env, episode_length=env.episode_length))
    (_, m3), (_, m4) = train(3), train(4)
    for key in m3:  # train(3)'s second seed (labelled 4) is train(4)'s first
        np.testing.assert_allclose(np.asarray(m3[key])[:, 1], np.asarray(m4[key])[:, 0],
                                   rtol=1e-5, atol=1e-6, err_msg=key)
    assert not np.allclose(np.asarray(m3["critic_loss"])[:, 0], np.asarray(m4["critic_loss"])[:, 0])


@pytest.mark.slow
def test_dm_control_cartpole_run_directory_is_read_by_compare_as_its_own_algorithm(tmp_path,
                                                                                   monkeypatch):
    """(Trained with a toy domain randomiser, pole mass, standing in for the task's, so that
    training with randomised models runs too.)"""
    config = small("env=CartpoleBalance", "env.impl=jax", "alg.total_timesteps=64",
                   "num_evals=2", "num_seeds=2")
    load = td3.load_playground
    monkeypatch.setattr(td3, "load_playground", lambda *a: load(*a)[:2] + (pole_mass_randomizer,))
    td3_dir = tmp_path / "td3_out"
    summary = td3.run(config, td3_dir)
    assert {p.name for p in td3_dir.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                                  "params_seed0.safetensors", "params_seed1.safetensors",
                                                  "learning_curve.png"}
    rows = (td3_dir / "metrics.csv").read_text().splitlines()
    assert rows[0] == ",".join(td3.METRIC_FIELDS) and len(rows) == 1 + 2 * 2
    assert json.loads((td3_dir / "summary.json").read_text())["env_steps"] == 64
    assert all(np.isfinite(summary["final_eval_return"]))
    from safetensors.numpy import load_file

    tensors = load_file(str(td3_dir / "params_seed1.safetensors"))
    assert any(k.startswith("actor/") for k in tensors) and any(k.startswith("target_critic/") for k in tensors)
    assert tensors["obs_norm/actor/mean"].shape == (5,)  # CartpoleBalance observation size

    # a PQN run directory as pqn_playground writes it (its algorithm comes from the path)
    pqn_dir = tmp_path / "runs" / "pqn_playground" / "CartpoleBalance" / "2026-01-01_s0"
    pqn_dir.mkdir(parents=True)
    (pqn_dir / "config.yaml").write_text("env:\n  name: CartpoleBalance\n")
    with open(pqn_dir / "metrics.csv", "w") as f:
        f.write(rows[0] + "\n")
        for seed in (0, 1):
            f.write(f"{seed},1,64,1.0,500.0,400.0,1,0.1,0.1,0.0,1.0,1.0,0.5,0.0001\n")
    (pqn_dir / "summary.json").write_text(json.dumps({"env": "CartpoleBalance"}))
    runs = compare.load_runs([tmp_path])
    assert sorted(r["algorithm"] for r in runs) == ["pqn_playground", "td3_playground"]
    assert {r["domain"] for r in runs} == {"dm_control"}
    report = compare.write_report(runs, tmp_path / "report").read_text()
    assert "| CartpoleBalance | td3_playground |" in report
    assert "| CartpoleBalance | pqn_playground |" in report
    # an interrupted run (no summary.json yet) is still recognised, from config.yaml
    (td3_dir / "summary.json").unlink()
    assert compare.load_runs([td3_dir])[0]["algorithm"] == "td3_playground"


@pytest.mark.parametrize("precision", ["highest", "default"])
def test_make_train_applies_the_configs_matmul_precision_wherever_it_is_traced(precision):
    config = compose(PENDULUM + [f"matmul_precision={precision}", "alg.compute_dtype=float32"])
    env = GymnaxPendulum()
    # traced under the opposite global precision: the config's must win either way
    with jax.default_matmul_precision("default" if precision == "highest" else "highest"):
        text = jax.jit(td3.make_train(config, env=env, episode_length=env.episode_length)).lower(0).as_text()
    dots = [line for line in text.splitlines() if "dot_general" in line]
    assert dots and all(f"precision = [{precision.upper()}, {precision.upper()}]" in d
                        for d in dots), dots[:3]


def test_bfloat16_networks_compute_in_bf16_and_keep_float32_parameters():
    """alg.compute_dtype=bfloat16 (the presets', FastTD3's mixed precision): every hidden-layer
    matmul takes bf16 operands at the default precision even under a global 'highest' (which the
    physics and the float32 output layers keep), while parameters, critic values and actions stay
    float32."""
    config = compose(PENDULUM + ["matmul_precision=highest"])
    assert config["alg"]["compute_dtype"] == "bfloat16"
    env = GymnaxPendulum()  # no matmuls of its own: every dot below is a network's
    with jax.default_matmul_precision("highest"):
        text = jax.jit(td3.make_train(config, env=env, episode_length=env.episode_length)).lower(0).as_text()
    dots = [line for line in text.splitlines() if "dot_general" in line]
    operands = [re.search(r": \((tensor<[^>]*>), (tensor<[^>]*>)\)", d).groups() for d in dots]
    bf16 = [d for d, ops in zip(dots, operands) if all(o.endswith("xbf16>") for o in ops)]
    f32 = [d for d, ops in zip(dots, operands) if all(o.endswith("xf32>") for o in ops)]
    assert bf16 and f32 and len(bf16) + len(f32) == len(dots), dots[:3]  # no mixed operands
    assert all("precision = [DEFAULT, DEFAULT]" in d for d in bf16), bf16[:3]
    assert all("precision = [HIGHEST, HIGHEST]" in d for d in f32), f32[:3]
    # the float32 dots are the output layers (Q: one unit, the actor: one action here) and
    # their gradients: each has a dimension of size 1
    assert all(re.search(r"tensor<(\d+x)*1(x\d+)*xf32>", d) for d in f32), f32[:3]
    critic = td3.CriticEnsemble((32, 16), 2, True, "bfloat16")
    obs, act = jnp.ones((5, 3)), jnp.ones((5, 1))
    params = critic.init(jax.random.PRNGKey(0), obs, act)
    assert {x.dtype for x in jax.tree.leaves(params)} == {jnp.dtype(jnp.float32)}
    q = critic.apply(params, obs, act)
    q32 = td3.CriticEnsemble((32, 16), 2, True, "float32").apply(params, obs, act)
    assert q.dtype == jnp.float32 and q.shape == (2, 5)
    np.testing.assert_allclose(q, q32, rtol=0.05, atol=0.05)  # the same function, rounded
    actor = td3.Actor((16,), 1, True, 0.5, -2.0, 2.0, "bfloat16")
    a = actor.apply(actor.init(jax.random.PRNGKey(1), obs), obs)
    assert a.dtype == jnp.float32 and bool(jnp.all(jnp.abs(a) <= 2.0))
