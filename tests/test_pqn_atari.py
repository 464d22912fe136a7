"""Tests of purejaxql/pqn_atari.py: pieces against slow NumPy references, the envpool behaviour
the script relies on, config and error handling, and short runs on Pong and LunarLander."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, atari_step_rollout, compose
from references import random_episode_ends, reference_targets

from purejaxql import pqn_atari as pqn

envpool = pytest.importorskip("envpool")

# ---------------------------------------------------------------------------------------------
# Q(lambda) targets against a NumPy loop
# ---------------------------------------------------------------------------------------------


def test_q_lambda_targets_match_numpy_reference():
    rng = np.random.default_rng()
    T, N, A, gamma, lam = 9, 12, 5, 0.97, 0.65
    for _ in range(3):
        rewards, next_q = rng.normal(size=(T, N)), rng.normal(size=(T, N, A))
        term, trunc = random_episode_ends(rng, T, N, p_term=0.15)
        done = term | trunc
        got = pqn.q_lambda_targets(jnp.asarray(rewards), jnp.asarray(next_q), jnp.asarray(term),
                                   jnp.asarray(done), gamma, lam)
        np.testing.assert_allclose(got, reference_targets(rewards, next_q.max(-1), term, done, gamma, lam),
                                   rtol=1e-5, atol=1e-5)


def test_target_two_before_the_end_uses_the_value_of_its_own_next_state():
    rewards = jnp.zeros((2, 1))
    next_q = jnp.array([[[1.0, -3.0]], [[7.0, 100.0]]])  # the max picks action 0, then action 1
    no = jnp.zeros((2, 1), bool)
    g = pqn.q_lambda_targets(rewards, next_q, no, no, 1.0, 0.5)
    assert float(g[1, 0]) == pytest.approx(100.0)
    assert float(g[0, 0]) == pytest.approx(0.5 * 1.0 + 0.5 * 100.0)


def test_loss_ignores_masked_reset_steps():
    rng = np.random.default_rng()
    q, target = rng.normal(size=64), rng.normal(size=64)
    valid = rng.random(64) < 0.7
    expected = 0.5 * np.mean((q[valid] - target[valid]) ** 2)
    q_garbage = np.where(valid, q, 1e6)
    assert float(pqn.q_loss(jnp.asarray(q_garbage), jnp.asarray(target), jnp.asarray(valid))) == \
        pytest.approx(expected, rel=1e-5)


# ---------------------------------------------------------------------------------------------
# Exploration and scores
# ---------------------------------------------------------------------------------------------


def test_epsilon_decays_linearly_then_stays():
    start, end, frac = 1.0, 0.001, 0.1
    for p in np.linspace(0, 1, 21):
        expected = start + (end - start) * min(p / frac, 1.0)
        assert float(pqn.epsilon(p, start, end, frac)) == pytest.approx(expected, abs=1e-6)
    assert float(pqn.epsilon(0.05, start, end, frac)) == pytest.approx(0.5005, abs=1e-6)


def test_eps_greedy_is_greedy_or_uniform():
    q = jax.random.normal(jax.random.PRNGKey(np.random.randint(1 << 30)), (20000, 6))
    greedy = np.asarray(q.argmax(-1))
    a0 = np.asarray(pqn.eps_greedy(jax.random.PRNGKey(1), q, 0.0))
    np.testing.assert_array_equal(a0, greedy)
    a1 = np.asarray(pqn.eps_greedy(jax.random.PRNGKey(2), q, 1.0))
    assert np.all(np.abs(np.bincount(a1, minlength=6) / len(a1) - 1 / 6) < 0.02)
    a = np.asarray(pqn.eps_greedy(jax.random.PRNGKey(3), q, 0.3))
    # greedy with probability 0.7 + 0.3 / 6
    assert np.mean(a == greedy) == pytest.approx(0.7 + 0.3 / 6, abs=0.02)


def test_human_normalised_score_arithmetic():
    rng = np.random.default_rng()
    for game, (random, human) in [("Pong", (-20.7, 14.6)), ("Breakout", (1.7, 30.5)),
                                  ("SpaceInvaders", (148.0, 1668.7))]:
        score = rng.uniform(-50, 2000)
        assert pqn.human_normalized(f"{game}-v5", score) == pytest.approx(
            (score - random) / (human - random))
        assert pqn.human_normalized(f"{game}-v5", random) == pytest.approx(0.0)
        assert pqn.human_normalized(f"{game}-v5", human) == pytest.approx(1.0)
    # the Atari-57 table, every game named as envpool names it, human above random
    assert len(pqn.ATARI_REFERENCE_SCORES) == 57
    for game, (random, human) in pqn.ATARI_REFERENCE_SCORES.items():
        assert f"{game}-v5" in envpool.list_all_envs(), game
        assert human > random, game
    assert pqn.ATARI_REFERENCE_SCORES["Skiing"] == (-17098.1, -4336.9)  # negative scores
    assert np.isnan(pqn.human_normalized("LunarLander-v3", 200.0))


# ---------------------------------------------------------------------------------------------
# The envpool behaviour the script relies on (measured on envpool 1.2.5)
# ---------------------------------------------------------------------------------------------


def xla_rollout(name, num_envs, steps, seed=0, **kwargs):
    env = envpool.make(name, env_type="gymnasium", num_envs=num_envs, batch_size=num_envs,
                       seed=seed, **kwargs)
    handle, _, _, step = env.xla()
    obs0, _ = env.reset()
    n = env.action_space.n

    @jax.jit
    def roll(handle, rng):
        def body(h, key):
            action = jax.random.randint(key, (num_envs,), 0, n)
            h, (obs, reward, term, trunc, info) = step(h, action, jnp.arange(num_envs, dtype=jnp.int32))
            info = {k: v for k, v in info.items() if k in ("elapsed_step", "lives", "terminated", "reward")}
            return h, (obs, reward, term, trunc, info)
        return jax.lax.scan(body, handle, jax.random.split(rng, steps))[1]

    return obs0, jax.tree.map(np.asarray, roll(handle, jax.random.PRNGKey(seed)))


def test_envpool_returns_final_obs_then_a_reset_step():
    obs0, (obs, reward, term, trunc, info) = xla_rollout("LunarLander-v3", 3, 300)
    done = term | trunc
    assert done[:-1].any()
    el = info["elapsed_step"]
    for t, n in zip(*np.nonzero(done[:-1])):
        assert el[t + 1, n] == 0 and reward[t + 1, n] == 0 and not done[t + 1, n]  # reset step
        assert el[t, n] > 0
    assert (el == 0).sum() == done[:-1].sum()  # and no other reset steps


def test_envpool_atari_episodic_life_and_truncation():
    _, (obs, reward, term, trunc, info) = xla_rollout(
        "Breakout-v5", 2, 400, episodic_life=True, reward_clip=True, max_episode_steps=150)
    el, lives, game_over = info["elapsed_step"], info["lives"], info["terminated"].astype(bool)
    life_loss = term & ~game_over
    assert life_loss.any() and (trunc | game_over).any()
    for t, n in zip(*np.nonzero(life_loss[:-1])):  # a soft reset step: the game goes on
        assert el[t + 1, n] == el[t, n] and lives[t + 1, n] == lives[t, n] and reward[t + 1, n] == 0
        np.testing.assert_array_equal(obs[t + 1, n, :3], obs[t, n, 1:])  # frame stack continues
    for t, n in zip(*np.nonzero((trunc | game_over)[:-1])):
        assert el[t + 1, n] == 0
    assert el[trunc].max() == 150 and not term[trunc].any()


@pytest.mark.parametrize("name, kwargs", [("Breakout-v5", {"episodic_life": True}),
                                          ("LunarLander-v3", {})])
def test_envpool_ignores_the_action_of_the_step_after_done(name, kwargs):
    """Why the script masks those transitions out of learning."""
    def rollout(actions):
        env = envpool.make(name, env_type="gymnasium", num_envs=1, batch_size=1, seed=1, **kwargs)
        env.reset()
        out = [env.step(np.array([a]), np.arange(1)) for a in actions]
        return [o[0].copy() for o in out], [bool(o[2][0] or o[3][0]) for o in out]

    n = envpool.make_spec(name, **kwargs).action_space.n
    # seeded: with unseeded actions the first episode end could fall in the last few steps,
    # leaving the control span below too short to change anything (a flaky failure in CI)
    actions = np.random.default_rng(0).integers(0, n, 300)
    obs, done = rollout(actions)
    ends = np.flatnonzero(done[:-3])[:3]
    assert len(ends) and ends[0] + 30 <= len(actions)
    changed = actions.copy()
    changed[ends + 1] = (changed[ends + 1] + 1) % n
    obs_changed, _ = rollout(changed)
    for a, b in zip(obs, obs_changed):
        np.testing.assert_array_equal(a, b)
    control = actions.copy()
    span = slice(ends[0] + 2, ends[0] + 30)  # normal steps: their actions matter
    control[span] = (control[span] + 1) % n
    obs_control, _ = rollout(control)
    assert any(not np.array_equal(a, b) for a, b in zip(obs, obs_control))


def test_envpool_is_deterministic_given_env_seeds():
    a = xla_rollout("Breakout-v5", 2, 100, seed=3, repeat_action_probability=0.25)
    b = xla_rollout("Breakout-v5", 2, 100, seed=3, repeat_action_probability=0.25)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------------------------------------
# Config and errors
# ---------------------------------------------------------------------------------------------

TINY = ["alg.num_envs=4", "alg.num_steps=8", "alg.num_minibatches=2", "alg.num_epochs=1",
        "alg.mlp_hidden=[32,32]", "alg.total_timesteps=128", "num_logs=2"]


def atari_config(*overrides, env="Pong-v5"):
    return compose("pqn_atari", TINY + list(overrides) + [f"env={env}"])


def test_preset_is_the_authors():
    config = compose("pqn_atari")
    alg, kw = config["alg"], config["env_kwargs"]
    assert config["env"] == "Pong-v5" and alg["total_timesteps"] == 50_000_000
    assert (alg["num_envs"], alg["num_steps"], alg["num_epochs"], alg["num_minibatches"]) == (128, 32, 2, 32)
    assert (alg["lr"], alg["max_grad_norm"], alg["gamma"], alg["lam"]) == (2.5e-4, 10.0, 0.99, 0.65)
    assert (alg["eps_start"], alg["eps_finish"], alg["eps_decay"]) == (1.0, 0.001, 0.1)
    assert kw["episodic_life"] and kw["reward_clip"] and kw["repeat_action_probability"] == 0.0
    assert (kw["frame_skip"], kw["stack_num"], kw["noop_max"], kw["img_height"]) == (4, 4, 30, 84)
    assert config["wandb"]["mode"] == "disabled"


@pytest.mark.parametrize("override, fragment", [
    (["alg.num_minibatches=3"], "not divisible by alg.num_minibatches"),
    (["alg.total_timesteps=16"], "smaller than one update"),
    (["alg.num_envs=0"], "alg.num_envs must be a positive"),
    (["alg.num_steps=-4"], "alg.num_steps must be a positive"),
    (["num_seeds=0"], "num_seeds must be a positive"),
    (["alg.eps_decay=0"], "alg.eps_decay must lie in"),
    (["env_interface=ffi"], "env_interface must be 'auto', 'xla', 'callback' or 'host'"),
    (["alg.lam=1.5"], "alg.lam must lie in"),
    (["wandb.mode=cloud"], "wandb.mode must be"),
])
def test_bad_settings_fail_in_one_sentence(override, fragment):
    with pytest.raises(pqn.ConfigError, match=fragment) as err:
        pqn.make_train(atari_config(*override))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_unknown_env_lists_valid_names():
    with pytest.raises(pqn.ConfigError, match=r"Unknown env 'Pongg-v5' \(did you mean Pong-v5.*\); "
                                              r"valid Atari names are: .*Breakout-v5.*Pong-v5") as err:
        pqn.make_train(atari_config(env="Pongg-v5"))
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_continuous_actions_are_refused():
    with pytest.raises(pqn.ConfigError, match="Env 'Pendulum-v1' has a Box action space"):
        pqn.make_train(atari_config(env="Pendulum-v1"))


def test_wandb_is_optional(tmp_path):
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed")
    except ImportError:
        pass
    with pytest.raises(pqn.ConfigError, match="wandb is not installed"):
        pqn.run(atari_config("wandb.mode=offline", env="LunarLander-v3"), tmp_path)


def test_nan_stops_with_the_step_and_quantity_after_saving_metrics(tmp_path):
    config = atari_config("alg.total_timesteps=256", "num_logs=4", env="LunarLander-v3")
    config["alg"]["lr"] = float("inf")
    with pytest.raises(FloatingPointError, match=r"^Training diverged: the loss became NaN/Inf by "
                                                 r"update 2 \(env step 64\)"):
        pqn.run(config, tmp_path)
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("seed,update,env_steps,wall_time,eval_return") and len(lines) == 2


def test_inconsistent_env_rewards_are_reported(tmp_path, monkeypatch, capsys):
    """A learning reward whose sign differs from the raw reward's (clipping keeps the sign) means
    the env interface returned inconsistent data: the run warns and counts the steps."""
    make_env_step = pqn.make_env_step

    def flipped_raw(env, config, info):
        handle, step = make_env_step(env, config, info)

        def step_flipped(handle, actions):
            handle, (obs, reward, term, trunc, raw, game_over) = step(handle, actions)
            return handle, (obs, reward, term, trunc, -raw, game_over)
        return handle, step_flipped

    config = atari_config("alg.total_timesteps=256", "num_logs=2", "num_seeds=2",
                          env="LunarLander-v3")
    # no false alarm (LunarLander has no separate raw reward: raw is the reward itself; that the
    # Atari interfaces' raw and clipped rewards agree in sign is test_env_step_interfaces_agree)
    assert pqn.run(config, tmp_path / "clean")["reward_mismatch_steps"] == 0
    assert "Warning" not in capsys.readouterr().out
    monkeypatch.setattr(pqn, "make_env_step", flipped_raw)
    summary = pqn.run(config, tmp_path / "flipped")
    out = capsys.readouterr().out
    assert out.count("differ in sign, so the env interface returned inconsistent data") == 2
    # both seeds' steps counted (2 x 256); LunarLander's reward is nonzero almost always
    assert 400 < summary["reward_mismatch_steps"] <= 512
    rows = pqn.read_metrics(tmp_path / "flipped" / "metrics.csv")  # per seed and chunk
    assert len(rows) == 4 and all(r["reward_mismatch"] > 0 for r in rows)
    assert sum(r["reward_mismatch"] for r in rows) == summary["reward_mismatch_steps"]


# ---------------------------------------------------------------------------------------------
# Short runs: Pong (CNN), LunarLander (MLP, two seeds), reproducibility, the command line
# ---------------------------------------------------------------------------------------------


def train_by_chunks(config):
    """What `run` does: start the envs, compile run_chunk, call it once per logging chunk."""
    trainer = pqn.make_trainer(config)
    runner = trainer.start(jax.jit(trainer.init)(config["seed"]))
    run_chunk, chunks = trainer.compile(runner), []
    for _ in range(trainer.sizes["num_chunks"]):
        runner, metrics = run_chunk(runner)
        chunks.append(jax.device_get(metrics))
    return runner, {k: np.stack([m[k] for m in chunks]) for k in chunks[0]}


def train(config):
    """(final Runner, metrics [chunks, seeds]): every chunk in one jit (make_train), or where
    config's env interface is the host loop (GPUs), chunk by chunk as `run` does."""
    if pqn.env_interface(config) == "host":
        return train_by_chunks(config)
    return jax.block_until_ready(jax.jit(pqn.make_train(config))(config["seed"]))


def check_metrics(metrics, chunks, seeds):
    for key in ("loss", "q_mean", "target_mean", "epsilon", "lr"):
        value = np.asarray(metrics[key])
        assert value.shape == (chunks, seeds), key
        assert np.isfinite(value).all(), key
    assert np.asarray(metrics["finite_params"]).all() and np.asarray(metrics["finite_loss"]).all()
    assert np.asarray(metrics["episodes"]).shape == (chunks, seeds)


def test_pong_few_updates_on_cpu():
    config = atari_config()
    runner, metrics = train(config)
    check_metrics(metrics, chunks=2, seeds=1)
    params = runner.ts.params["params"]
    assert params["NatureCNN_0"]["Conv_0"]["kernel"].shape == (1, 8, 8, 4, 32)
    assert params["NatureCNN_0"]["Dense_0"]["kernel"].shape == (1, 7 * 7 * 64, 512)
    assert params["Dense_0"]["kernel"].shape == (1, 512, 6)  # Pong's minimal action set
    assert runner.obs.shape == (1, 4, 4, 84, 84) and runner.obs.dtype == jnp.uint8
    assert int(runner.update) == 4


def test_lunar_lander_vector_path_two_seeds():
    config = atari_config("alg.total_timesteps=1024", "num_seeds=2", env="LunarLander-v3")
    runner, metrics = train(config)
    check_metrics(metrics, chunks=2, seeds=2)
    params = runner.ts.params["params"]
    assert "NatureCNN_0" not in params
    assert params["MLP_0"]["Dense_0"]["kernel"].shape == (2, 8, 32)
    assert params["Dense_0"]["kernel"].shape == (2, 32, 4)
    assert np.asarray(metrics["episodes"]).sum() > 0  # random-ish landers crash within 1024 steps
    ret = np.asarray(metrics["eval_return"])
    assert np.isfinite(ret[np.asarray(metrics["episodes"]) > 0]).all()
    # the two seeds differ (own parameters and own envs)
    a, b = np.asarray(params["Dense_0"]["kernel"])
    assert not np.array_equal(a, b)


def test_seed_i_of_a_vmapped_run_starts_as_the_single_run_labelled_seed_plus_i():
    pair = jax.jit(pqn.make_trainer(atari_config("num_seeds=2", env="LunarLander-v3")).init)(0)
    single = jax.jit(pqn.make_trainer(atari_config(env="LunarLander-v3")).init)(1)
    for a, b in zip(jax.tree.leaves(pair), jax.tree.leaves(single)):
        np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(b)[0])


def test_same_seed_reproduces_identical_metrics():
    """On LunarLander (the loop is the same for every env; Pong's CNN runs in the test above)."""
    config = atari_config("alg.total_timesteps=512", env="LunarLander-v3")
    _, ma = train(config)
    _, mb = train(config)
    for key in ma:
        np.testing.assert_array_equal(np.asarray(ma[key]), np.asarray(mb[key]), err_msg=key)
    config["seed"] = 1
    _, mc = train(config)
    assert not np.array_equal(np.asarray(ma["loss"]), np.asarray(mc["loss"]))


def test_env_step_interfaces_agree_on_an_atari_game():
    """make_env_step's two interfaces, on two pools with the same env seeds and actions, return
    the same observations, clipped and raw rewards, life-loss terminals and game ends."""
    config = atari_config("env_threads=1", env="Breakout-v5")
    outs = {}
    for interface in ("xla", "callback"):
        config["env_interface"] = interface
        outs[interface] = atari_step_rollout(pqn, config, 400)
    for a, b in zip(outs["xla"], outs["callback"]):
        np.testing.assert_array_equal(a, b)
    _, reward, term, trunc, raw, game_over = outs["xla"]
    assert term.any() and not np.array_equal(term, game_over)  # lives lost before the game ends
    assert (raw >= reward).all() and raw.max() >= 1  # raw scores, rewards clipped to 1
    np.testing.assert_array_equal(np.sign(raw), np.sign(reward))  # what the runs check on the fly


def test_callback_and_host_interfaces_train_exactly_as_the_xla_one():
    """env_interface=callback (envpool's Python step in an io_callback) and env_interface=host
    (the GPU default: the envs step from a Python loop between jitted pieces) must give the same
    episodes, metrics and parameters as envpool's XLA step (LunarLander's MLP, 2 seeds; the Atari
    outputs of the interfaces are compared above)."""
    steps = ["alg.total_timesteps=512", "num_seeds=2"]
    on_cpu = jax.default_backend() == "cpu"
    assert pqn.env_interface(atari_config()) == ("xla" if on_cpu else "host")
    runs = {interface: train_by_chunks(atari_config(*steps, f"env_interface={interface}",
                                                    env="LunarLander-v3"))
            for interface in ("xla", "callback", "host")}
    ra, ma = runs["xla"]
    assert ma["episodes"].sum() > 0  # episodes ended, so resets were compared too
    for name in ("callback", "host"):
        rb, mb = runs[name]
        for key in ma:
            np.testing.assert_array_equal(ma[key], mb[key], err_msg=f"{name}: {key}")
        for a, b in zip(jax.tree.leaves(ra.ts.params), jax.tree.leaves(rb.ts.params)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
        np.testing.assert_array_equal(np.asarray(ra.obs), np.asarray(rb.obs), err_msg=name)
        assert int(rb.update) == int(ra.update) == 512 // 32  # every update ran
    with pytest.raises(pqn.ConfigError, match="^env_interface=host steps the envs from Python"):
        jax.jit(pqn.make_train(atari_config(*steps, "env_interface=host",
                                            env="LunarLander-v3")))(0)


def test_host_loop_compiles_nothing_after_trainer_compile(caplog):
    """Trainer.compile warms every jitted piece of the host loop up, so that training (and the
    steps/s it logs) runs no compilation."""
    config = atari_config("num_seeds=2", "env_interface=host", env="LunarLander-v3")
    trainer = pqn.make_trainer(config)
    runner = trainer.start(jax.jit(trainer.init)(0))
    run_chunk = trainer.compile(runner)
    with jax.log_compiles(), caplog.at_level("WARNING", logger="jax"):
        for _ in range(trainer.sizes["num_chunks"]):
            runner, metrics = run_chunk(runner)
        jax.block_until_ready(metrics)
    compiled = [r.getMessage() for r in caplog.records if "ompil" in r.getMessage()]
    assert not compiled, compiled
    assert int(runner.update) == trainer.sizes["num_updates"]


def test_command_line_run(tmp_path):
    """`env=<name>` on the command line is the plain key, not pqn_playground's env group."""
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "purejaxql" / "pqn_atari.py"), "env=LunarLander-v3",
           *TINY, "alg.total_timesteps=256", f"hydra.run.dir={out}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "LunarLander-v3 takes no episodic_life" in proc.stdout
    assert "[LunarLander-v3] 256/256 env steps (100%)" in proc.stdout
    assert {p.name for p in out.iterdir()} >= {"config.yaml", "metrics.csv", "summary.json",
                                              "params_seed0.safetensors"}
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 and rows[1].startswith("0,4,128,")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "LunarLander-v3" and summary["env_steps"] == 256
    assert summary["env_interface"] == "xla"
    assert summary["env_step_seconds"] is None and summary["env_step_share"] is None  # host only
    from safetensors.numpy import load_file

    tensors = load_file(str(out / "params_seed0.safetensors"))
    assert tensors["q/params/MLP_0/Dense_0/kernel"].shape == (8, 32)

    bad = subprocess.run(cmd[:2] + ["env=Pongg-v5", f"hydra.run.dir={tmp_path / 'bad'}"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert bad.returncode != 0 and "Unknown env 'Pongg-v5'" in bad.stderr


@pytest.mark.parametrize("precision", ["highest", "default"])
def test_make_train_applies_the_configs_matmul_precision_wherever_it_is_traced(precision):
    config = atari_config("env_interface=xla", f"matmul_precision={precision}", env="LunarLander-v3")
    # traced under the opposite global precision: the config's must win either way
    with jax.default_matmul_precision("default" if precision == "highest" else "highest"):
        text = jax.jit(pqn.make_train(config)).lower(config["seed"]).as_text()
    dots = [line for line in text.splitlines() if "dot_general" in line]
    assert dots and all(f"precision = [{precision.upper()}, {precision.upper()}]" in d
                        for d in dots), dots[:3]
