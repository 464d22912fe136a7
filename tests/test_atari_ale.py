"""pqn_atari.py's ale-py backend (env_backend=ale, for where envpool cannot be installed): the
envpool behaviour ALEVectorEnv presents to the script (raw rewards, life losses as terminals
followed by a soft reset step while the game goes on, reset steps that ignore their action,
time limits in agent steps), the backend choice and its errors, and a short Pong run through the
script and mode=eval."""

import importlib

import jax
import numpy as np
import pytest
from conftest import atari_step_rollout, compose

from purejaxql import pqn_atari as pqn

pytest.importorskip("ale_py")

TINY = ["alg.num_envs=4", "alg.num_steps=8", "alg.num_minibatches=2", "alg.num_epochs=1",
        "alg.total_timesteps=128", "num_logs=2", "env_backend=ale"]


def ale_config(*overrides, env="Pong-v5"):
    return compose("pqn_atari", TINY + list(overrides) + [f"env={env}"])


def rollout(env, actions):
    """Step `env` (reset first) through actions [T, N]; stacked outputs and info."""
    env.reset()
    out = [env.step(a) for a in actions]
    obs, reward, term, trunc = (np.stack([o[i] for o in out]) for i in range(4))
    info = {k: np.stack([o[4][k] for o in out])
            for k in ("lives", "reward", "terminated", "episode_frame_number")}
    return obs, reward, term, trunc, info


def breakout(n=2, max_episode_steps=None, seed=0):
    return pqn.ALEVectorEnv("breakout", list(range(seed, seed + n)), 1, episodic_life=True,
                            reward_clip=True, max_episode_steps=max_episode_steps)


def test_life_loss_is_a_terminal_then_a_soft_reset_step_as_in_envpool():
    actions = np.random.default_rng(0).integers(0, 4, (600, 2))
    obs, reward, term, trunc, info = rollout(breakout(), actions)
    game_over = info["terminated"]
    life_loss = term & ~game_over
    assert life_loss.any() and game_over.any()
    for t, n in zip(*np.nonzero(life_loss[:-1])):  # a soft reset step: the game goes on
        assert info["lives"][t + 1, n] == info["lives"][t, n] >= 1 and reward[t + 1, n] == 0
        assert info["episode_frame_number"][t + 1, n] > info["episode_frame_number"][t, n]
        np.testing.assert_array_equal(obs[t + 1, n, :3], obs[t, n, 1:])  # frame stack goes on
    for t, n in zip(*np.nonzero((game_over | trunc)[:-1])):  # a reset step: a new game
        assert info["lives"][t + 1, n] == 5 and reward[t + 1, n] == 0
        assert info["episode_frame_number"][t + 1, n] < info["episode_frame_number"][t, n]
    assert set(np.unique(reward)) <= {0.0, 1.0} and (info["reward"] >= reward).all()


def test_rewards_are_clipped_for_learning_and_raw_in_info():
    env = pqn.ALEVectorEnv("space_invaders", [0, 1], 1, reward_clip=True)
    _, reward, *_, info = rollout(env, np.random.default_rng(0).integers(0, 6, (300, 2)))
    np.testing.assert_array_equal(reward, np.sign(info["reward"]))
    assert info["reward"].max() >= 5  # an invader is worth 5 to 30 points


def test_life_losses_are_served_again_as_in_envpool():
    """Envpool presses FIRE after a life loss (use_fire_reset): a NOOP-only Breakout player
    loses all five lives within a few hundred steps on both backends, never stalling."""
    envpool = pytest.importorskip("envpool")

    noop = np.zeros((400, 2), np.int32)
    _, _, term, _, info = rollout(breakout(), noop)
    pool = envpool.make("Breakout-v5", env_type="gymnasium", num_envs=2, batch_size=2,
                        episodic_life=True, reward_clip=True)
    pool.reset()
    envpool_game_over = np.stack([pool.step(a)[4]["terminated"] for a in noop]).astype(bool)
    for game_over in (info["terminated"], envpool_game_over):
        assert game_over.any(0).all()  # every env's game ended
    assert (term & ~info["terminated"]).sum(0).min() >= 4  # by losing its lives one by one


def test_the_steps_after_a_game_ends_or_a_life_is_lost_ignore_their_action():
    """As with envpool: the reason the script masks reset steps out of learning."""
    actions = np.random.default_rng(1).integers(0, 4, (400, 1))
    obs, _, term, trunc, info = rollout(breakout(1, max_episode_steps=60), actions)
    ends = np.flatnonzero((term | trunc)[:-3, 0])[:4]
    assert (term & ~info["terminated"])[ends, 0].any() and trunc[ends, 0].any()
    changed = actions.copy()
    changed[ends + 1] = (changed[ends + 1] + 1) % 4
    np.testing.assert_array_equal(obs, rollout(breakout(1, max_episode_steps=60), changed)[0])
    control = actions.copy()
    control[ends[0] + 2: ends[0] + 30] = (control[ends[0] + 2: ends[0] + 30] + 1) % 4
    assert not np.array_equal(obs, rollout(breakout(1, max_episode_steps=60), control)[0])


def test_time_limit_counts_agent_steps_and_is_a_truncation():
    env = pqn.ALEVectorEnv("pong", [0, 1], 1, max_episode_steps=50)  # no game ends in 200
    _, _, term, trunc, info = rollout(env, np.zeros((200, 2), np.int64))
    assert not term.any() and trunc.any()
    for n in range(2):
        ends = np.flatnonzero(trunc[:, n])
        assert ends[0] + 1 == 50 and (np.diff(ends) == 51).all()  # 50 steps, then a reset step


def test_env_seeds_fix_the_games():
    actions = np.random.default_rng(2).integers(0, 4, (150, 2))
    a, b = rollout(breakout(seed=5), actions), rollout(breakout(seed=5), actions)
    for x, y in zip(a[:4], b[:4]):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], rollout(breakout(seed=7), actions)[0])  # other seeds
    sticky = [rollout(pqn.ALEVectorEnv("breakout", [5, 6], 1, repeat_action_probability=0.25),
                      actions)[0] for _ in range(2)]
    np.testing.assert_array_equal(*sticky)  # sticky actions' draws come from the seeds too


def hide_modules(monkeypatch, *names):
    """Make importlib.import_module fail for `names` (as if not installed); returns the set."""
    real, hidden = importlib.import_module, set(names)

    def import_module(name, *args):
        if name in hidden:
            raise ImportError(name)
        return real(name, *args)

    monkeypatch.setattr(importlib, "import_module", import_module)
    return hidden


def test_backend_choice_and_its_errors(monkeypatch):
    assert pqn.env_info(ale_config()).backend == "ale"
    with pytest.raises(pqn.ConfigError, match="^env_backend must be 'auto', 'envpool' or 'ale'"):
        pqn.validate(ale_config("env_backend=gym"))
    with pytest.raises(pqn.ConfigError, match="^Unknown env 'Pongg-v5' for env_backend=ale "
                                              r"\(did you mean Pong-v5"):
        pqn.env_info(ale_config(env="Pongg-v5"))
    with pytest.raises(pqn.ConfigError, match="LunarLander-v3 need envpool"):
        pqn.env_info(ale_config(env="LunarLander-v3"))
    with pytest.raises(pqn.ConfigError, match="^env_backend=ale has no XLA step"):
        pqn.env_info(ale_config("env_interface=xla"))
    assert pqn.env_interface(ale_config(), "ale") == ("callback" if jax.default_backend() == "cpu"
                                                      else "host")

    hidden = hide_modules(monkeypatch, "envpool")
    assert pqn.env_backend({"env_backend": "auto"}) == "ale"
    with pytest.raises(pqn.ConfigError, match=r"^env_backend=envpool needs envpool, which does "
                                              r"not import; .*\.\[atari\]"):
        pqn.env_backend({"env_backend": "envpool"})
    hidden.add("ale_py")
    with pytest.raises(pqn.ConfigError, match="^pqn_atari.py needs envpool or ale-py"):
        pqn.env_backend({"env_backend": "auto"})


def test_envpool_names_of_every_reference_game():
    names = pqn.ale_names()
    assert names["MontezumaRevenge-v5"] == "montezuma_revenge" and names["Pong-v5"] == "pong"
    assert all(f"{game}-v5" in names for game in pqn.ATARI_REFERENCE_SCORES)


def test_script_step_through_ale():
    config = ale_config("env_kwargs.max_episode_steps=80", env="Breakout-v5")
    obs, reward, term, trunc, raw, game_over = atari_step_rollout(pqn, config, 300)
    assert obs.shape == (300, 4, 4, 84, 84) and obs.dtype == np.uint8
    assert (term & ~game_over).any() and trunc.any() and (game_over <= term).all()
    assert (raw >= reward).all()


def test_pong_trains_and_evaluates_through_ale_where_envpool_is_missing(tmp_path, monkeypatch):
    hide_modules(monkeypatch, "envpool")
    config = ale_config("env_kwargs.max_episode_steps=10", "env_threads=1", "env_backend=auto")
    config["run_dir"] = str(tmp_path)
    summary = pqn.run(config, tmp_path)
    assert summary["env_backend"] == "ale"
    assert summary["env_interface"] == ("callback" if jax.default_backend() == "cpu" else "host")
    assert summary["env_steps"] == 128
    rows = pqn.read_metrics(tmp_path / "metrics.csv")
    assert len(rows) == 2 and all(np.isfinite(r["loss"]) for r in rows)
    assert sum(r["episodes"] for r in rows) > 0  # 10-step games ended and were scored
    assert pqn.read_yaml(tmp_path / "config.yaml")["env_backend"] == "ale"  # auto, resolved
    result = pqn.evaluate_run(tmp_path, 2)
    assert result["env_backend"] == "ale" and result["env_kwargs"]["max_episode_steps"] == 10
    (seed,) = result["seeds"]
    assert all(float(r).is_integer() and -21 <= r <= 21 for r in seed["returns"])  # raw points
    assert seed["steps"] == [10, 10]  # games end at the time limit
    assert summary["final_eval_return"][0] is not None
