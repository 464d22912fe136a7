"""Discrete PQN on Atari (and other discrete-action envpool tasks such as LunarLander).

PQN (Gallici et al., 2025) is online Q-learning with Q(lambda) targets over short rollouts from
many parallel environments, LayerNorm in the network, several epochs of minibatch updates per
rollout, and no replay buffer or target network:

  act     epsilon-greedy on Q(s_t, .), epsilon linear from 1 to 0.001 over the first 10%
  target  G_t = r_t + gamma (1 - term_t) [(1 - lam_t) max_a Q(s'_t, a) + lam_t G_{t+1}],
          lam_t = 0 where the episode ended and at the last rollout step, computed once per
          rollout with the current network
  loss    0.5 (Q(s_t, a_t) - G_t)^2, averaged over the valid transitions of a minibatch

Q is the Nature CNN (32 8x8/4, 64 4x4/2, 64 3x3/1, dense 512) for image observations or an MLP
for vector observations, both with LayerNorm + ReLU after every hidden layer; the torso is
picked from the observation shape.

Environments run in envpool. On CPU they are stepped from inside the jit (envpool's XLA
interface), so a logging chunk of training is one jitted function (lax.scan over updates, over
rollout steps, epochs and minibatches). On GPUs both in-jit interfaces returned wrong env data,
so there the envs step from a Python loop between a jitted policy step and a jitted update
(`env_interface=host`, the same computation: on CPU it trains bit for bit as the XLA step
does). Where envpool is not installed, Atari games run in ale-py's vector env (see
`env_backend` and ALEVectorEnv, which presents the envpool behaviour below) through an
io_callback or the host loop. `run` calls each chunk from a Python loop that checkpoints between
chunks and can resume (`make_train` gives every chunk in one jit, for xla and callback). Seeds
are vmapped: one pool of num_seeds * num_envs envs, seed i owning envs
[i * num_envs, (i + 1) * num_envs). Envpool's episode bookkeeping, as measured on
1.2.5:

  * At the step where an episode ends (done = terminated | truncated) envpool returns the true
    final observation; it resets on the NEXT step, which ignores the action and returns the
    first observation of the new episode with reward 0. That "reset step" is no transition of
    the MDP and is masked out of the loss (valid_t = not done_{t-1}). So s'_t is always the
    observation returned by step t, and truncated episodes bootstrap from their true final
    state. Its value max_a Q(s'_t, a) is the Q computed to act at step t + 1 (same network).
  * With episodic life a life loss sets terminated (a terminal for learning, lam cut and no
    bootstrap). The next step is again a reset step (action ignored, reward 0), but a soft one:
    envpool plays random no-ops and FIRE (use_fire_reset) and the game goes on;
    info["elapsed_step"] is not reset and the frame stack continues. The end of the game, which
    scores are reported over (in training and in mode=eval), is info["terminated"] or a
    truncation.
  * info["reward"] is the raw, unclipped reward: reported scores use it, learning the clipped one.

    python purejaxql/pqn_atari.py env=Pong-v5
    python purejaxql/pqn_atari.py env=Breakout-v5 alg.lr=1e-4 num_seeds=3 wandb.mode=online
    python purejaxql/pqn_atari.py env=LunarLander-v3 alg.total_timesteps=2000000
    python purejaxql/pqn_atari.py resume=runs/pong          # continue a crashed run
    python purejaxql/pqn_atari.py mode=eval|plot run_dir=runs/pong

A checkpoint holds the TrainState (parameters, optimiser state, RNG) of every seed and the
update counter, not the envs: their state lives in envpool's C++ pool and cannot be saved, so a
resumed run resets them (fresh games) and its metrics are not those of the uninterrupted run.
"""

import csv
import difflib
import json
import math
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.experimental import io_callback

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


class ConfigError(ValueError):
    """A bad setting, reported in one sentence before anything is compiled."""


# ----------------------------------------------------------------------------------------------
# Reference scores and validation
# ----------------------------------------------------------------------------------------------

# game: (random, human) scores of the 57 games as tabulated by Badia et al. (2020, Agent57),
# the usual table for human-normalised scores (checked against three public copies of it).
ATARI_REFERENCE_SCORES = {
    "Alien": (227.8, 7127.7), "Amidar": (5.8, 1719.5), "Assault": (222.4, 742.0),
    "Asterix": (210.0, 8503.3), "Asteroids": (719.1, 47388.7), "Atlantis": (12850.0, 29028.1),
    "BankHeist": (14.2, 753.1), "BattleZone": (2360.0, 37187.5), "BeamRider": (363.9, 16926.5),
    "Berzerk": (123.7, 2630.4), "Bowling": (23.1, 160.7), "Boxing": (0.1, 12.1),
    "Breakout": (1.7, 30.5), "Centipede": (2090.9, 12017.0), "ChopperCommand": (811.0, 7387.8),
    "CrazyClimber": (10780.5, 35829.4), "Defender": (2874.5, 18688.9),
    "DemonAttack": (152.1, 1971.0), "DoubleDunk": (-18.6, -16.4), "Enduro": (0.0, 860.5),
    "FishingDerby": (-91.7, -38.7), "Freeway": (0.0, 29.6), "Frostbite": (65.2, 4334.7),
    "Gopher": (257.6, 2412.5), "Gravitar": (173.0, 3351.4), "Hero": (1027.0, 30826.4),
    "IceHockey": (-11.2, 0.9), "Jamesbond": (29.0, 302.8), "Kangaroo": (52.0, 3035.0),
    "Krull": (1598.0, 2665.5), "KungFuMaster": (258.5, 22736.3), "MontezumaRevenge": (0.0, 4753.3),
    "MsPacman": (307.3, 6951.6), "NameThisGame": (2292.3, 8049.0), "Phoenix": (761.4, 7242.6),
    "Pitfall": (-229.4, 6463.7), "Pong": (-20.7, 14.6), "PrivateEye": (24.9, 69571.3),
    "Qbert": (163.9, 13455.0), "Riverraid": (1338.5, 17118.0), "RoadRunner": (11.5, 7845.0),
    "Robotank": (2.2, 11.9), "Seaquest": (68.4, 42054.7), "Skiing": (-17098.1, -4336.9),
    "Solaris": (1236.3, 12326.7), "SpaceInvaders": (148.0, 1668.7), "StarGunner": (664.0, 10250.0),
    "Surround": (-10.0, 6.5), "Tennis": (-23.8, -8.3), "TimePilot": (3568.0, 5229.2),
    "Tutankham": (11.4, 167.6), "UpNDown": (533.4, 11693.2), "Venture": (0.0, 1187.5),
    "VideoPinball": (16256.9, 17667.9), "WizardOfWor": (563.5, 4756.5),
    "YarsRevenge": (3092.9, 54576.9), "Zaxxon": (32.5, 9173.3),
}


def human_normalized(env_name: str, score: float) -> float:
    """(score - random) / (human - random) for games in the table, NaN for other envs."""
    game = env_name.split("-")[0]
    if game not in ATARI_REFERENCE_SCORES:
        return float("nan")
    random, human = ATARI_REFERENCE_SCORES[game]
    return (score - random) / (human - random)


def validate(config: dict) -> None:
    """Fail fast, in one sentence per problem, on settings that cannot train."""
    alg = config["alg"]
    for key in ("num_envs", "num_steps", "num_epochs", "num_minibatches", "total_timesteps"):
        if not (isinstance(alg[key], (int, float)) and alg[key] > 0):
            raise ConfigError(f"alg.{key} must be a positive number, got {alg[key]!r}.")
    for key in ("num_seeds", "num_logs", "checkpoint_every"):
        value = config.get(key, 1)
        if not (isinstance(value, int) and value > 0):
            raise ConfigError(f"{key} must be a positive integer, got {value!r}.")
    batch = alg["num_envs"] * alg["num_steps"]
    if batch % alg["num_minibatches"]:
        raise ConfigError(
            f"alg.num_envs * alg.num_steps = {batch} is not divisible by "
            f"alg.num_minibatches = {alg['num_minibatches']}; pick sizes that divide evenly."
        )
    if alg["total_timesteps"] < batch:
        raise ConfigError(
            f"alg.total_timesteps = {alg['total_timesteps']:.0f} is smaller than one update "
            f"(alg.num_envs * alg.num_steps = {batch} env steps); raise it or shrink the batch."
        )
    if not 0.0 < alg["eps_decay"] <= 1.0:
        raise ConfigError(f"alg.eps_decay must lie in (0, 1], got {alg['eps_decay']!r}.")
    for key in ("gamma", "lam", "eps_start", "eps_finish"):
        if not 0.0 <= alg[key] <= 1.0:
            raise ConfigError(f"alg.{key} must lie in [0, 1], got {alg[key]!r}.")
    if config.get("env_backend", "auto") not in ("auto", "envpool", "ale"):
        raise ConfigError(f"env_backend must be 'auto', 'envpool' or 'ale', "
                          f"got {config['env_backend']!r}.")
    if config.get("env_interface", "auto") not in ("auto", "xla", "callback", "host"):
        raise ConfigError(f"env_interface must be 'auto', 'xla', 'callback' or 'host', "
                          f"got {config['env_interface']!r}.")
    if config["wandb"]["mode"] not in ("disabled", "offline", "online"):
        raise ConfigError(f"wandb.mode must be 'disabled', 'offline' or 'online', "
                          f"got {config['wandb']['mode']!r}.")


def env_backend(config: dict) -> str:
    """'envpool', or 'ale' (ale-py's vector env, the fallback where envpool cannot be installed
    or imported). `auto` takes envpool where it imports, else ale-py. (`validate` checks the
    setting's value.)"""
    import importlib

    choice = config.get("env_backend", "auto")
    for backend, module, extra in (("envpool", "envpool", "atari"), ("ale", "ale_py", "ale")):
        try:
            importlib.import_module(module)
            found = True
        except Exception:  # not installed, or installed but broken (e.g. an FFI version error)
            found = False
        if choice == backend and not found:
            raise ConfigError(f"env_backend={backend} needs {module}, which does not import; "
                              f"pip install -e '.[{extra}]' or set env_backend=auto.")
        if choice == "auto" and found:
            return backend
    if choice == "auto":
        raise ConfigError("pqn_atari.py needs envpool or ale-py and neither is installed; "
                          "pip install -e '.[atari]' (envpool) or -e '.[ale]' (ale-py).")
    return choice


def atari_names() -> list[str]:
    from envpool.registration import registry

    return sorted(n for n, spec in registry.specs.items() if spec[0] == "envpool.atari")


def ale_names() -> dict[str, str]:
    """envpool-style names (MontezumaRevenge-v5) of ale-py's ROMs -> ale-py's ids."""
    from ale_py.roms import get_all_rom_ids

    camel = lambda rom: "".join(part.capitalize() for part in rom.split("_"))  # noqa: E731
    return {f"{camel(rom)}-v5": rom for rom in get_all_rom_ids()}


def check_env_name(name: str, backend: str = "envpool") -> None:
    if backend == "ale":
        valid = sorted(ale_names())
        listing = (f"ale-py has the Atari games {', '.join(valid)} (vector tasks such as "
                   f"LunarLander-v3 need envpool)")
    else:
        import envpool

        valid = envpool.list_all_envs()
        listing = (f"valid Atari names are: {', '.join(atari_names())}; envpool.list_all_envs() "
                   f"lists all {len(valid)} envpool names, of which those with discrete actions "
                   f"and image or vector observations (such as LunarLander-v3 and CartPole-v1) "
                   f"work here too")
    if name in valid:
        return
    close = difflib.get_close_matches(name, valid, n=3)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    where = " for env_backend=ale" if backend == "ale" else ""
    raise ConfigError(f"Unknown env '{name}'{where}{hint}; {listing}.")


class EnvInfo(NamedTuple):
    obs_shape: tuple
    obs_dtype: Any
    num_actions: int
    kwargs: dict  # env settings, in envpool's names (those of env_kwargs the env takes)
    backend: str = "envpool"  # env_backend(config)


def env_info(config: dict) -> EnvInfo:
    """Check the env can be used here and resolve its kwargs (those it does not take are dropped:
    the Atari settings of the preset mean nothing to a vector env)."""
    name, backend = config["env"], env_backend(config)
    check_env_name(name, backend)
    if backend == "ale":
        if config.get("env_interface", "auto") == "xla":
            raise ConfigError("env_backend=ale has no XLA step; set env_interface=auto, "
                              "callback or host.")
        accepted = set(ALE_KWARGS)
    else:
        import envpool

        accepted = set(envpool.make_spec(name).config._fields)
    requested = {k: v for k, v in (config.get("env_kwargs") or {}).items() if v is not None}
    dropped = sorted(set(requested) - accepted)
    if dropped:
        print(f"{name} takes no {', '.join(dropped)}; ignoring these env_kwargs.")
    kwargs = {k: v for k, v in requested.items() if k in accepted}
    if backend == "ale":
        env = ALEVectorEnv(ale_names()[name], [0], 1, **kwargs)
        obs_space, action_space = env.env.single_observation_space, env.env.single_action_space
        env.close()
    else:
        spec = envpool.make_spec(name, **kwargs)
        obs_space, action_space = spec.observation_space, spec.action_space
    if not hasattr(action_space, "n"):
        raise ConfigError(f"Env '{name}' has a {type(action_space).__name__} action space, "
                          f"but this script needs discrete actions.")
    shape = tuple(obs_space.shape)
    if len(shape) not in (1, 3):
        raise ConfigError(f"Env '{name}' has observations of shape {shape}, but this script takes "
                          f"images (channels, height, width) or flat vectors.")
    return EnvInfo(shape, np.dtype(obs_space.dtype), int(action_space.n), kwargs, backend)


# env_kwargs (envpool's names) -> ale-py AtariVectorEnv's; None: handled by ALEVectorEnv
ALE_KWARGS = dict(episodic_life=None, reward_clip=None, max_episode_steps=None,
                  repeat_action_probability="repeat_action_probability", frame_skip="frameskip",
                  noop_max="noop_max", stack_num="stack_num", img_height="img_height",
                  img_width="img_width", gray_scale="grayscale", use_fire_reset="use_fire_reset",
                  full_action_space="full_action_space")


class ALEVectorEnv:
    """ale-py's AtariVectorEnv with envpool's behaviour: reset() -> (obs, info) and
    step(actions) -> (obs, reward, terminated, truncated, info), info["reward"] the raw reward
    and info["terminated"] the end of the game; the step after every done is a reset step that
    ignores its action and returns reward 0 (ALE's next-step autoreset after a game ends).

    Envpool's episodic life and reward clipping are done here, as ALE's clipping keeps no raw
    reward and its episodic life restarts the whole game at a life loss. A life loss is
    `terminated` while the game goes on, and the next step is envpool's soft reset: the game
    continues with FIRE (with use_fire_reset, in games that have it; else NOOP) in place of the
    agent's action and reward 0. (Envpool also plays a few random no-ops there; this does not.)
    max_episode_steps counts agent steps, as in envpool (27000 by default, i.e. 108k frames
    at frame_skip 4)."""

    def __init__(self, game: str, env_seed, num_threads: int, episodic_life=False,
                 reward_clip=False, max_episode_steps=None, **kwargs):
        import ale_py
        from ale_py.vector_env import AtariVectorEnv

        kwargs = {ALE_KWARGS[k]: v for k, v in kwargs.items()}
        frames = (max_episode_steps or 27000) * kwargs.get("frameskip", 4)
        self.env = AtariVectorEnv(game, len(env_seed), batch_size=len(env_seed),
                                  num_threads=num_threads, episodic_life=False,
                                  reward_clipping=False, max_num_frames_per_episode=frames,
                                  autoreset_mode="NextStep", **kwargs)
        actions = list(self.env.ale.get_action_set())
        fire = kwargs.get("use_fire_reset", True) and ale_py.Action.FIRE in actions
        self.soft_reset_action = actions.index(ale_py.Action.FIRE) if fire else 0
        self.env_seed = np.asarray(env_seed, np.int64)
        self.episodic_life, self.reward_clip, self.lives = episodic_life, reward_clip, None
        self.soft_reset = np.zeros(len(env_seed), bool)  # the last step lost a life

    def reset(self):
        # seeded the first time; later resets (a resumed run, or train called again) go on
        # from the envs' RNGs, as envpool's do
        obs, info = self.env.reset(seed=self.env_seed if self.lives is None else None)
        self.lives, self.soft_reset[:] = info["lives"], False
        return obs, info

    def step(self, actions):
        actions = np.where(self.soft_reset, self.soft_reset_action, actions).astype(np.int32)
        obs, raw, game_over, trunc, info = self.env.step(actions)
        raw = np.where(self.soft_reset, 0.0, raw).astype(np.float32)
        life_lost = (info["lives"] < self.lives) & ~game_over & self.episodic_life
        self.soft_reset, self.lives = life_lost & ~trunc, info["lives"]  # (a truncation resets)
        reward = np.sign(raw) if self.reward_clip else raw
        return obs, reward, game_over | life_lost, trunc, dict(
            info, reward=raw, terminated=game_over)

    def close(self):
        self.env.close()


def make_envs(config: dict, info: EnvInfo, env_seed: list):
    """len(env_seed) envs of config['env'] with info's settings, the j-th seeded with
    env_seed[j], on info's backend."""
    if info.backend == "ale":
        return ALEVectorEnv(ale_names()[config["env"]], env_seed, config["env_threads"],
                            **info.kwargs)
    import envpool

    return envpool.make(config["env"], env_type="gymnasium", num_envs=len(env_seed),
                        batch_size=len(env_seed), env_seed=env_seed,
                        num_threads=config["env_threads"], **info.kwargs)


def make_pool(config: dict, info: EnvInfo):
    """One pool for all seeds; seed i's env j gets env seed (seed + i) * num_envs + j, so seed i of
    a multi-seed run sees the envs of a single-seed run with seed + i."""
    n = config["alg"]["num_envs"]
    return make_envs(config, info, [(config["seed"] + i) * n + j
                                    for i in range(config["num_seeds"]) for j in range(n)])


GPU_WARNING = ("Warning: on GPUs the env data of both in-jit env interfaces failed this "
               "project's check (NVIDIA H200, jax 0.11.2, envpool 1.2.5: the callback's outputs "
               "differed from envpool's own with 128 envs and 16 threads; the XLA step passed the "
               "check but gave garbage rewards in training), so treat the scores of this run as "
               "unverified: env_interface=host (the GPU default) steps the envs outside the jit.")


def env_interface(config: dict, backend: str = "envpool") -> str:
    """'xla' (envpool's XLA custom calls inside the jit), 'callback' (the envs' Python step in
    an io_callback inside the jit) or 'host' (the envs' Python step from a Python loop, between
    jitted policy and update steps: no env call inside any jit). `auto` takes xla for envpool on
    CPU and host elsewhere: on GPUs both in-jit interfaces returned wrong env data (see
    GPU_WARNING), while the host loop hands XLA only what envpool returned. The ale backend takes
    the callback on CPU too."""
    choice = config.get("env_interface", "auto")
    if choice == "auto":
        if jax.default_backend() != "cpu":
            return "host"
        return "xla" if backend == "envpool" else "callback"
    return choice


def step_shapes(n: int, info: EnvInfo) -> tuple:
    """Shapes and dtypes of one step's outputs for n envs: (obs, reward, terminated, truncated,
    raw reward, game over)."""
    vec = lambda dtype: jax.ShapeDtypeStruct((n,), dtype)  # noqa: E731
    return (jax.ShapeDtypeStruct((n,) + info.obs_shape, info.obs_dtype), vec(jnp.float32),
            vec(jnp.bool_), vec(jnp.bool_), vec(jnp.float32), vec(jnp.bool_))


def make_env_step(env, config: dict, info: EnvInfo):
    """(handle, step) for all num_seeds * num_envs envs. For xla and callback, step(handle,
    actions) -> (handle, (obs, reward, terminated, truncated, raw reward, game over)) is
    callable inside jit, and `handle` orders the steps: envpool's XLA handle, or for the callback
    a step counter that each callback takes and returns (a data dependency; an ordered
    io_callback's effect token made XLA's GPU compiler fail on an H100, 'Check failed:
    shape.IsArray() || shape.IsTuple()'). For host, step(actions) -> the same outputs as NumPy
    arrays, called from Python (the handle is an unused counter)."""
    n = config["num_seeds"] * config["alg"]["num_envs"]

    def unpack(reward, term, trunc, out):  # info: unclipped reward, game end (Atari)
        return (reward, term.astype(bool), trunc.astype(bool), out.get("reward", reward),
                out.get("terminated", term).astype(bool))

    interface = env_interface(config, info.backend)
    if interface == "xla":
        handle, _, _, xla_step = env.xla()
        env_ids = jnp.arange(n, dtype=jnp.int32)

        def step(handle, actions):
            handle, (obs, reward, term, trunc, out) = xla_step(handle, actions, env_ids)
            return handle, (obs,) + unpack(reward, term, trunc, out)
        return handle, step

    shapes = step_shapes(n, info)

    def host_step(actions):  # owned copies: nothing handed to JAX aliases envpool's memory
        obs, reward, term, trunc, out = env.step(np.asarray(actions))
        return tuple(np.array(x, s.dtype) for x, s in zip(
            (obs,) + unpack(reward, term, trunc, out), shapes))

    if interface == "host":
        return np.zeros((), np.int32), host_step

    def counted_step(handle, actions):
        return np.asarray(handle + 1, np.int32), host_step(actions)

    def step(handle, actions):
        return io_callback(counted_step, (jax.ShapeDtypeStruct((), jnp.int32), shapes),
                           handle, actions)
    return np.zeros((), np.int32), step


# ----------------------------------------------------------------------------------------------
# Network: LayerNorm + ReLU after every hidden layer
# ----------------------------------------------------------------------------------------------


class NatureCNN(nn.Module):
    """Mnih et al. (2015) torso on [..., C, H, W] uint8 frames."""

    @nn.compact
    def __call__(self, x):
        x = jnp.moveaxis(x, -3, -1).astype(jnp.float32) / 255.0
        init = nn.initializers.he_normal()
        for features, kernel, stride in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
            x = nn.Conv(features, (kernel, kernel), (stride, stride), padding="VALID",
                        kernel_init=init)(x)
            x = nn.relu(nn.LayerNorm()(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        return nn.relu(nn.LayerNorm()(nn.Dense(512, kernel_init=init)(x)))


class MLP(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x):
        x = x.astype(jnp.float32)
        for width in self.hidden:
            x = nn.relu(nn.LayerNorm()(nn.Dense(width)(x)))
        return x


class QNetwork(nn.Module):
    """Q(s, .) for all actions; the CNN torso for images, the MLP for vectors."""

    num_actions: int
    image: bool
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        x = NatureCNN()(obs) if self.image else MLP(self.hidden)(obs)
        return nn.Dense(self.num_actions)(x)


# ----------------------------------------------------------------------------------------------
# Q(lambda) targets, loss, exploration
# ----------------------------------------------------------------------------------------------


def q_lambda_targets(rewards, next_q, terminated, done, gamma, lam):
    """Peng's Q(lambda) returns over a rollout; rewards/terminated/done [T, N], next_q [T, N, A]:

        G_t = r_t + gamma * (1 - term_t) * [(1 - lam_t) * max_a Q(s'_t, a) + lam_t * G_{t+1}]

    s'_t is the true next state. The trace is cut (lam_t = 0) where the episode ended (s_{t+1}
    belongs to a new episode) and at the last step (no G_T), so target T-1 bootstraps from
    max Q(s'_{T-1}) and target T-2 mixes max Q(s'_{T-2}) with G_{T-1}.
    """
    next_values = next_q.max(-1)
    lam_t = jnp.where(done, 0.0, lam).at[-1].set(0.0)

    def backward(next_return, x):
        r, v, term, l = x
        g = r + gamma * (1.0 - term) * ((1.0 - l) * v + l * next_return)
        return g, g

    _, targets = jax.lax.scan(
        backward, next_values[-1], (rewards, next_values, terminated.astype(jnp.float32), lam_t),
        reverse=True,
    )
    return targets


def q_loss(q_taken, targets, valid):
    """0.5 * squared TD error, averaged over valid transitions (reset steps have valid = 0)."""
    valid = valid.astype(jnp.float32)
    return 0.5 * jnp.sum(valid * (q_taken - targets) ** 2) / jnp.maximum(valid.sum(), 1.0)


def epsilon(progress, start, end, decay_fraction):
    """Exploration rate, linear from start to end over the first decay_fraction of training."""
    return start + (end - start) * jnp.clip(progress / decay_fraction, 0.0, 1.0)


def eps_greedy(rng, q, eps):
    """A uniformly random action with probability eps, else argmax_a q; q [..., A]."""
    k_action, k_explore = jax.random.split(rng)
    random_action = jax.random.randint(k_action, q.shape[:-1], 0, q.shape[-1])
    explore = jax.random.uniform(k_explore, q.shape[:-1]) < eps
    return jnp.where(explore, random_action, q.argmax(-1))


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


class TrainState(NamedTuple):  # one per seed (leading seed axis in the runner)
    params: Any
    opt_state: Any
    rng: jax.Array


class Runner(NamedTuple):
    ts: TrainState
    handle: jax.Array  # envpool's XLA handle or the callback's step counter (unused by host)
    obs: jax.Array  # [seeds, envs, ...] observation to act on next
    score: jax.Array  # raw score of each env's current game
    clipped_score: jax.Array  # the same with clipped rewards
    prev_done: jax.Array  # the last step ended an episode: the next step is a reset step
    update: jax.Array


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    reward: jax.Array  # what learning sees (clipped for Atari)
    terminated: jax.Array  # no bootstrap (a life loss with episodic life, or game over)
    done: jax.Array  # terminated | truncated: the Q(lambda) trace is cut
    valid: jax.Array  # False at reset steps (the step after done)
    q: jax.Array  # Q(obs, .) used to act; Q(s'_{t-1}, .) for the previous step's target
    game_over: jax.Array  # the game (score episode) ended
    game_score: jax.Array  # raw score of the game that ended (0 elsewhere)
    game_clipped: jax.Array  # its clipped-reward return
    reward_mismatch: jax.Array  # sign(reward) != sign(raw reward): the env returned inconsistent data


def schedule_sizes(config: dict) -> dict:
    """Updates, logging chunks and batch sizes implied by the config."""
    alg = config["alg"]
    batch = alg["num_envs"] * alg["num_steps"]
    num_updates = int(alg["total_timesteps"]) // batch
    num_chunks = min(config["num_logs"], num_updates)
    updates_per_chunk = num_updates // num_chunks
    return dict(batch=batch, minibatch=batch // alg["num_minibatches"], num_chunks=num_chunks,
                updates_per_chunk=updates_per_chunk, num_updates=num_chunks * updates_per_chunk)


class Checkpoint(NamedTuple):
    """What a checkpoint holds: the TrainState of every seed and the update counter. The envs'
    state is not in it: it lives in envpool's C++ pool, which cannot be saved."""

    ts: TrainState
    update: jax.Array


class Trainer(NamedTuple):
    """What `make_trainer` builds. TrainStates and Runners hold every seed (leading seed axis)."""

    sizes: dict  # schedule_sizes(config)
    init: Callable  # init(seed) -> TrainState of seeds seed, seed+1, ...
    start: Callable  # start(ts, update) -> Runner on freshly reset envs (host call, not jit-able)
    run_chunk: Callable  # run_chunk(runner) -> (runner, metrics per seed): one logging chunk
    compile: Callable  # compile(runner) -> run_chunk ready for it, compiled (what `run` calls)
    train: Callable  # train(seed) -> (final Runner, metrics [chunks, seeds]): every chunk in one jit
    network: nn.Module
    info: EnvInfo
    env_seconds: Callable  # host: () -> seconds spent inside the envs' step so far; else None


def seed_keys(seed, num_seeds: int):
    """One PRNG key per vmapped seed. Seed i of a `num_seeds` run is labelled `seed + i` in the
    metrics and trains from PRNGKey(seed + i), exactly as the single run `seed=seed+i` does."""
    if jnp.ndim(seed) != 0 or not jnp.issubdtype(jnp.result_type(seed), jnp.integer):
        # a PRNG key (as purejaxrl's train takes) would broadcast into extra seeds unnoticed
        raise TypeError(f"train(seed) takes one integer seed, e.g. train(0), but got a "
                        f"{jnp.result_type(seed)}{list(jnp.shape(seed))} value (the PRNG keys are "
                        f"made inside, one per seed).")
    return jax.vmap(jax.random.PRNGKey)(seed + jnp.arange(num_seeds))


def make_trainer(config: dict, log_fn: Callable | None = None) -> Trainer:
    """Build the pieces of training (see Trainer) on one envpool of num_seeds * num_envs envs.

    `run` calls `start` (which resets every env on the host) and then `run_chunk` from a Python
    loop over chunks, checkpointing between them. For xla and callback, run_chunk is jit-able
    and the env handle (envpool's XLA handle, or the callback's step counter) is an array in the
    Runner, threaded from one call to the next, so the first envpool step follows the reset and
    every later one the step before. For host, run_chunk is a Python loop over updates whose
    pieces are jitted, the same computation with the env step between them. `train` runs every
    chunk inside one jit (resetting the envs through an io_callback first; not for host),
    calling `log_fn(chunk, metrics)` on the host after each chunk, for tests and benchmarks.
    """
    validate(config)
    alg = config["alg"]
    info = env_info(config)
    sizes = schedule_sizes(config)
    num_seeds, num_envs, num_steps = config["num_seeds"], alg["num_envs"], alg["num_steps"]
    env = make_pool(config, info)
    handle, env_step_fn = make_env_step(env, config, info)
    host = env_interface(config, info.backend) == "host"

    network = QNetwork(info.num_actions, image=len(info.obs_shape) == 3,
                       hidden=tuple(alg["mlp_hidden"]))
    grad_steps = sizes["num_updates"] * alg["num_epochs"] * alg["num_minibatches"]
    lr = optax.constant_schedule(alg["lr"])
    if alg["lr_linear_decay"]:  # to 0 over training (clipped: float rounding ends it at -1e-11)
        decay = optax.linear_schedule(alg["lr"], 0.0, grad_steps)
        lr = lambda count: jnp.maximum(decay(count), 0.0)  # noqa: E731
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.radam(lr))
    gamma, lam = alg["gamma"], alg["lam"]
    q_all = jax.vmap(network.apply)  # over seeds: params [S], obs [S, N, ...] -> [S, N, A]

    def per_seed(x):  # [S * N, ...] -> [S, N, ...]
        return x.reshape((num_seeds, num_envs) + x.shape[1:])

    def reset_envs():
        obs, _ = env.reset()
        return np.asarray(obs, info.obs_dtype)

    def init(rng) -> TrainState:
        rng, k_init = jax.random.split(rng)
        params = network.init(k_init, jnp.zeros((1,) + info.obs_shape, info.obs_dtype))
        return TrainState(params, tx.init(params), rng)

    def learn(ts: TrainState, traj: Transition, last_q, rng):
        """One seed: Q(lambda) targets, then epochs x minibatches of updates. traj is [T, N]."""
        next_q = jnp.concatenate([traj.q[1:], last_q[None]], axis=0)  # Q(s'_t, .)
        targets = q_lambda_targets(traj.reward, next_q, traj.terminated, traj.done, gamma, lam)
        batch = {"obs": traj.obs, "action": traj.action, "target": targets, "valid": traj.valid}
        batch = jax.tree.map(lambda x: x.reshape((sizes["batch"],) + x.shape[2:]), batch)

        def loss_fn(params, mb):
            q = network.apply(params, mb["obs"])
            q_taken = jnp.take_along_axis(q, mb["action"][:, None], axis=-1)[:, 0]
            valid = mb["valid"].astype(jnp.float32)
            q_mean = jnp.sum(valid * q_taken) / jnp.maximum(valid.sum(), 1.0)
            return q_loss(q_taken, mb["target"], valid), q_mean

        def minibatch_step(carry, mb):
            params, opt_state = carry
            (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), (loss, q_mean)

        def epoch(carry, key):
            perm = jax.random.permutation(key, sizes["batch"])
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((alg["num_minibatches"], -1) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, mbs)

        (params, opt_state), (loss, q_mean) = jax.lax.scan(
            epoch, (ts.params, ts.opt_state), jax.random.split(rng, alg["num_epochs"]))
        valid = traj.valid.astype(jnp.float32)
        target_mean = jnp.sum(valid * targets) / jnp.maximum(valid.sum(), 1.0)
        return ts._replace(params=params, opt_state=opt_state), dict(
            loss=loss.mean(), q_mean=q_mean.mean(), target_mean=target_mean)

    # One update = begin (keys, epsilon), a rollout of num_steps env steps (act, step the envs,
    # record), then learn. The in-jit interfaces scan the rollout inside one jitted update; the
    # host interface runs the same pieces from Python with the env step between them.
    def begin(runner: Runner):
        ts = runner.ts
        eps = epsilon(runner.update / sizes["num_updates"], alg["eps_start"], alg["eps_finish"],
                      alg["eps_decay"])
        keys = jax.vmap(lambda k: jax.random.split(k, 3))(ts.rng)  # [S, 3, 2]
        step_keys = jax.vmap(lambda k: jax.random.split(k, num_steps))(keys[:, 1]).swapaxes(0, 1)
        return ts._replace(rng=keys[:, 0]), eps, step_keys, keys[:, 2]

    def act(params, obs, key, eps):  # key [S, 2]
        q = q_all(params, obs)
        return q, jax.vmap(eps_greedy, in_axes=(0, 0, None))(key, q, eps).astype(jnp.int32)

    def record(carry, obs, action, q, out):
        """The transition of one env step, and each env's running scores."""
        score, clipped, prev_done = carry
        next_obs, reward, term, trunc, raw, game_end = map(per_seed, out)  # raw: unclipped
        game_over = game_end | trunc
        score, clipped, done = score + raw, clipped + reward, term | trunc
        tr = Transition(obs, action, reward, term, done, ~prev_done, q, game_over,
                        jnp.where(game_over, score, 0.0), jnp.where(game_over, clipped, 0.0),
                        jnp.sign(reward) != jnp.sign(raw))
        return (next_obs, jnp.where(game_over, 0.0, score), jnp.where(game_over, 0.0, clipped),
                done), tr

    def finish(runner: Runner, ts, eps, traj: Transition, after, learn_key):
        """Targets and updates per seed (max_a Q(s'_{T-1}, a) needs one more forward pass)."""
        obs, score, clipped, prev_done = after
        last_q = q_all(ts.params, obs)
        traj_s = jax.tree.map(lambda x: x.swapaxes(0, 1), traj)  # [S, T, N, ...]
        ts, m = jax.vmap(learn)(ts, traj_s, last_q, learn_key)
        m.update(games=traj.game_over.sum((0, 2)), score_sum=traj.game_score.sum((0, 2)),
                 clipped_sum=traj.game_clipped.sum((0, 2)), epsilon=jnp.full(num_seeds, eps),
                 reward_mismatch=traj.reward_mismatch.sum((0, 2)))
        return Runner(ts, runner.handle, obs, score, clipped, prev_done, runner.update + 1), m

    def update_step(runner: Runner, _):  # xla and callback: the whole update inside the jit
        ts, eps, step_keys, learn_key = begin(runner)

        def env_step(carry, key):  # all seeds in one envpool call per step
            handle, obs, *scores = carry
            q, action = act(ts.params, obs, key, eps)
            handle, out = env_step_fn(handle, action.reshape(-1))
            after, tr = record(scores, obs, action, q, out)
            return (handle, *after), tr

        carry = (runner.handle, runner.obs, runner.score, runner.clipped_score, runner.prev_done)
        (handle, *after), traj = jax.lax.scan(env_step, carry, step_keys)
        return finish(runner._replace(handle=handle), ts, eps, traj, after, learn_key)

    def record_all(runner: Runner, steps):  # host: the rollout's transitions from its outputs
        """steps: num_steps (action, q, env outputs) tuples; the obs acted on at step t is the
        runner's for t = 0 and the one step t - 1 returned after that."""
        obs = jnp.stack([runner.obs] + [per_seed(out[0]) for _, _, out in steps[:-1]])
        xs = (obs,) + jax.tree.map(lambda *x: jnp.stack(x), *steps)  # [T, ...]
        carry = (runner.obs, runner.score, runner.clipped_score, runner.prev_done)
        after, traj = jax.lax.scan(lambda c, x: record(c[1:], *x), carry, xs)
        return traj, after  # after: the last obs and scores

    jit_begin = jax.jit(begin)
    jit_act = jax.jit(lambda params, obs, step_keys, t, eps: act(  # obs [S, N, ...] or [S * N, ...]
        params, obs.reshape((num_seeds, num_envs) + info.obs_shape), step_keys[t], eps))
    jit_finish = jax.jit(lambda runner, ts, eps, steps, learn_key: finish(
        runner, ts, eps, *record_all(runner, steps), learn_key))

    env_clock = [0.0]  # host: seconds inside env_step_fn (summary.json: env_step_seconds)

    def host_update(runner: Runner):  # host: the envs step in Python between jitted calls
        ts, eps, step_keys, learn_key = jit_begin(runner)
        obs, steps = runner.obs, []
        for t in range(num_steps):
            q, action = jit_act(ts.params, obs, step_keys, np.int32(t), eps)
            actions = np.asarray(action).reshape(-1)  # waits for the policy step: one sync a step
            t0 = time.perf_counter()
            out = env_step_fn(actions)
            env_clock[0] += time.perf_counter() - t0
            out = jax.device_put(out)
            steps.append((action, q, out))
            obs = out[0]
        return jit_finish(runner, ts, eps, steps, learn_key)

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def chunk_metrics(runner: Runner, m):  # m: every update's metrics, stacked
        games = m["games"].sum(0)  # per seed
        metrics = {k: m[k].mean(0) for k in ("loss", "q_mean", "target_mean")}
        metrics.update(
            eval_return=m["score_sum"].sum(0) / games,  # NaN where no game ended
            train_return=m["clipped_sum"].sum(0) / games,
            episodes=games, epsilon=m["epsilon"][-1], reward_mismatch=m["reward_mismatch"].sum(0),
            lr=jnp.full(num_seeds, lr(runner.update * alg["num_epochs"] * alg["num_minibatches"])),
            finite_loss=jnp.isfinite(m["loss"]).all(0),
            finite_params=jax.vmap(finite)(runner.ts.params),
        )
        return metrics

    def run_chunk(runner: Runner):
        if host:  # a Python loop over the chunk's updates
            ms = []
            for _ in range(sizes["updates_per_chunk"]):
                runner, m = host_update(runner)
                ms.append(m)
            return runner, jit_chunk_metrics(runner, ms)
        runner, m = jax.lax.scan(update_step, runner, None, sizes["updates_per_chunk"])
        return runner, chunk_metrics(runner, m)

    jit_chunk_metrics = jax.jit(lambda runner, ms: chunk_metrics(  # host: ms, one per update
        runner, jax.tree.map(lambda *x: jnp.stack(x), *ms)))

    def compile_chunk(runner: Runner):
        """run_chunk, compiled for `runner`: one donated executable for xla and callback; for
        host the loop, after a first call of each jitted piece on stand-in inputs (they are
        pure: no env steps), so that the first chunk is not slowed by compilation."""
        if not host:
            return jax.jit(run_chunk, donate_argnums=0).lower(runner).compile()
        ts, eps, step_keys, learn_key = jit_begin(runner)
        out = tuple(jnp.zeros(x.shape, x.dtype) for x in step_shapes(num_seeds * num_envs, info))
        jit_act(ts.params, out[0], step_keys, np.int32(0), eps)  # the obs that steps return ...
        q, action = jit_act(ts.params, runner.obs, step_keys, np.int32(0), eps)  # ... the runner's
        _, m = jit_finish(runner, ts, eps, [(action, q, out)] * num_steps, learn_key)
        jax.block_until_ready(jit_chunk_metrics(runner, [m] * sizes["updates_per_chunk"]))
        return run_chunk

    def init_all(seed) -> TrainState:
        return jax.vmap(init)(seed_keys(seed, num_seeds))

    def runner_from(ts, env_handle, obs, update) -> Runner:
        def zeros(dtype=jnp.float32):  # separate buffers: run_chunk's donated inputs must not alias
            return jnp.zeros((num_seeds, num_envs), dtype)

        return Runner(ts, env_handle, per_seed(obs), zeros(), zeros(), zeros(bool),
                      jnp.asarray(update, jnp.int32))

    def start(ts: TrainState, update=0) -> Runner:
        """Reset every env (now, on the host) and start a Runner from them at `update`; call it
        before the first run_chunk, and on resume (the envs then start fresh games)."""
        return runner_from(ts, jnp.asarray(handle), jnp.asarray(reset_envs()), update)

    def train(seed):
        if host:
            raise ConfigError("env_interface=host steps the envs from Python between jitted "
                              "steps, so training cannot be one jitted function; use run() (the "
                              "script) or Trainer.start and run_chunk, or env_interface=xla.")
        ts = init_all(seed)
        obs = io_callback(
            reset_envs, jax.ShapeDtypeStruct((num_seeds * num_envs,) + info.obs_shape,
                                             info.obs_dtype))
        # the first envpool step must follow the reset: make the handle depend on it
        env_handle, obs = jax.lax.optimization_barrier((jnp.asarray(handle), obs))
        runner = runner_from(ts, env_handle, obs, 0)

        def chunk(runner, i):
            runner, metrics = run_chunk(runner)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return runner, metrics

        # the config's precision wherever train is traced (run() also sets it globally)
        with jax.default_matmul_precision(config["matmul_precision"]):
            return jax.lax.scan(chunk, runner, jnp.arange(sizes["num_chunks"]))

    return Trainer(sizes, init_all, start, run_chunk, compile_chunk, train, network, info,
                   lambda: env_clock[0] if host else None)


def make_train(config: dict, log_fn: Callable | None = None):
    """Return `train(seed) -> (final Runner, metrics [chunks, seeds])`, jit-able (see make_trainer).

    Every call of `train` first resets the pool, so the same function can run again, but
    envpool's RNGs carry on: for a bit-identical repeat build a new one with make_train.
    """
    return make_trainer(config, log_fn).train


# ----------------------------------------------------------------------------------------------
# Logging, checkpoints and the run directory
# ----------------------------------------------------------------------------------------------

ALGORITHM = "pqn_atari"  # summary.json's "algorithm", how purejaxql/compare.py groups runs
METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "human_normalized", "episodes", "loss", "q_mean", "target_mean", "epsilon", "lr",
                 "reward_mismatch"]  # steps whose learning and raw rewards differ in sign (0 unless
                                     # the env interface returned inconsistent data)
FINITE_CHECKS = [("finite_loss", "loss"), ("finite_params", "Q-network parameters")]
CHECKPOINT = "checkpoint.safetensors"
# Settings that may change when a run is resumed: they do not affect what is trained.
RESUME_FREE = ("mode", "run_dir", "resume", "checkpoint_every", "eval", "wandb", "env_threads",
               "env_interface", "env_backend")


def count(n: float) -> str:
    for unit, size in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= size:
            return f"{n / size:.2f}{unit}"
    return f"{n:.0f}"


class RunLogger:
    """Host-side logger: writes one metrics row per seed per chunk, prints a progress line,
    logs to wandb if enabled, and stops the run on NaN/Inf after saving what was logged.
    `rows`: the rows a resumed run keeps (already in metrics.csv, which is then appended to)."""

    def __init__(self, config, sizes, run_dir: Path | None, wandb_run=None, print_fn=print,
                 rows: list | None = None):
        self.config, self.sizes, self.wandb, self.print = config, sizes, wandb_run, print_fn
        self.path = None if run_dir is None else Path(run_dir) / "metrics.csv"
        self.rows, self.t0 = list(rows or []), None
        self.last_return = float("nan")
        for row in self.rows:  # a resumed run's progress line goes on from the last score
            if not math.isnan(row["eval_return"]):
                self.last_return = row["eval_return"]
        if self.path is not None and rows is None:
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(METRIC_FIELDS)

    def start(self, elapsed: float = 0.0):
        """Start the wall clock, `elapsed` seconds in (a resumed run's time so far)."""
        self.t0 = time.time() - elapsed

    def __call__(self, chunk, metrics):
        chunk = int(chunk)
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        update = (chunk + 1) * self.sizes["updates_per_chunk"]
        env_steps = update * self.sizes["batch"]
        elapsed = time.time() - (self.t0 or time.time())
        seeds = self.config["seed"] + np.arange(self.config["num_seeds"])
        metrics["human_normalized"] = np.array(
            [human_normalized(self.config["env"], float(r)) for r in metrics["eval_return"]])
        rows = []
        for i, seed in enumerate(seeds):
            row = dict(seed=int(seed), update=update, env_steps=env_steps, wall_time=elapsed)
            row.update({k: float(metrics[k][i]) for k in METRIC_FIELDS if k in metrics})
            rows.append(row)
        self.rows += rows
        if self.path is not None:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, METRIC_FIELDS).writerows(rows)
        if self.wandb is not None:
            self.wandb.log({**{k: float(np.nanmean(metrics[k])) if np.isfinite(metrics[k]).any()
                               else float("nan") for k in METRIC_FIELDS[4:]},
                            "env_steps": env_steps, "wall_time": elapsed}, step=env_steps)
        ret = metrics["eval_return"]
        if np.isfinite(ret).any():
            self.last_return = float(np.nanmean(ret))
        total = self.sizes["num_updates"] * self.sizes["batch"]
        sps = env_steps * len(seeds) / max(elapsed, 1e-9)
        eta = (total - env_steps) * len(seeds) / max(sps, 1e-9)
        hns = human_normalized(self.config["env"], self.last_return)
        self.print(
            f"[{self.config['env']}] {count(env_steps)}/{count(total)} env steps "
            f"({100 * env_steps / total:.0f}%) | {sps:,.0f} steps/s | return {self.last_return:.1f}"
            + ("" if math.isnan(hns) else f" (human-normalised {hns:.2f})")
            + f" over {len(seeds)} seed(s) | elapsed {elapsed:.0f}s | ETA {eta:.0f}s"
        )
        mismatch = int(metrics["reward_mismatch"].sum())
        if mismatch:  # clipping keeps the sign: the env interface returned inconsistent data
            self.print(f"Warning: in {mismatch} env steps up to env step {env_steps} the reward "
                       "learned from and the raw reward differ in sign, so the env interface "
                       "returned inconsistent data and the scores are unreliable; check it with "
                       "python benchmarks/atari_interface_check.py on this machine.")
        for key, name in FINITE_CHECKS:
            bad = np.flatnonzero(~metrics[key].astype(bool))
            if bad.size:
                where = f" (seed {int(seeds[bad[0]])})" if len(seeds) > 1 else ""
                raise FloatingPointError(
                    f"Training diverged: the {name} became NaN/Inf by update {update} "
                    f"(env step {env_steps}){where}; metrics so far are in "
                    f"{self.path or 'memory'}. Try a lower alg.lr or alg.max_grad_norm."
                )


def read_metrics(path: Path) -> list[dict]:
    """metrics.csv as a list of rows (numbers as float, seed/update/env_steps as int)."""
    with open(path, newline="") as f:
        return [{k: (int(float(v)) if k in ("seed", "update", "env_steps") else float(v))
                 for k, v in row.items()} for row in csv.DictReader(f)]


def read_yaml(path: Path) -> dict:
    import yaml

    return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}


def save_params(ts: TrainState, config: dict, run_dir: Path, update: int) -> list[Path]:
    """Q-network parameters, one safetensors file per seed (the update they are from in the
    file's metadata), each written atomically."""
    from flax.core import unfreeze
    from flax.traverse_util import flatten_dict
    from safetensors.numpy import save_file

    paths = []
    for i in range(config["num_seeds"]):
        params = unfreeze(jax.tree.map(lambda x: np.asarray(x[i]), ts.params))
        tensors = {f"q/{k}": np.ascontiguousarray(v)
                   for k, v in flatten_dict(params, sep="/").items()}
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path.with_suffix(".tmp")), metadata={"update": str(int(update))})
        os.replace(path.with_suffix(".tmp"), path)
        paths.append(path)
    return paths


def save_checkpoint(state: Checkpoint, run_dir: Path, chunks_done: int, update: int,
                    wall_time: float) -> Path:
    """The TrainState of all seeds (parameters, optimiser states, RNG keys) and the update
    counter, one tensor per leaf named by its path, written atomically; where the run stands goes
    in the file's metadata. The envs' state (in envpool's C++ pool) cannot be saved."""
    from safetensors.numpy import save_file

    leaves, _ = jax.tree_util.tree_flatten_with_path(jax.device_get(state))
    tensors = {jax.tree_util.keystr(path): np.array(x) for path, x in leaves}
    meta = dict(chunks_done=chunks_done, update=update, wall_time=wall_time)
    tmp = run_dir / (CHECKPOINT + ".tmp")
    save_file(tensors, str(tmp), metadata={k: json.dumps(v) for k, v in meta.items()})
    os.replace(tmp, run_dir / CHECKPOINT)
    return run_dir / CHECKPOINT


def load_checkpoint(run_dir: Path, template) -> tuple[Checkpoint, dict]:
    """The Checkpoint saved by save_checkpoint, in the structure of `template` (e.g. the
    jax.eval_shape of one built from init), and the checkpoint's metadata."""
    from safetensors import safe_open

    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    with safe_open(str(run_dir / CHECKPOINT), framework="numpy") as f:
        meta = {k: json.loads(v) for k, v in f.metadata().items()}
        names = set(f.keys())
        for path, spec in paths:
            name = jax.tree_util.keystr(path)
            x = f.get_tensor(name) if name in names else None
            if x is None or x.shape != spec.shape or x.dtype != spec.dtype:
                raise ConfigError(
                    f"The checkpoint in {run_dir} does not fit this config and code (state "
                    f"{name} is {'missing' if x is None else f'{x.dtype}{list(x.shape)}'}, "
                    f"expected {spec.dtype}{list(spec.shape)}).")
            leaves.append(jax.device_put(x))
    return jax.tree_util.tree_unflatten(treedef, leaves), meta


def checkpoint_template(trainer: Trainer, seed) -> Checkpoint:
    return jax.eval_shape(lambda s: Checkpoint(trainer.init(s), jnp.zeros((), jnp.int32)), seed)


def config_difference(saved: dict, config: dict) -> str | None:
    """The first training setting that differs between two configs, or None."""
    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    a, b = flat(saved), flat(config)
    for key in sorted(set(a) | set(b)):
        if key in RESUME_FREE or key.split(".")[0] in RESUME_FREE:
            continue
        if a.get(key, "<unset>") != b.get(key, "<unset>"):
            return (f"{key} is {a.get(key, '<unset>')!r} in the run's config.yaml but "
                    f"{b.get(key, '<unset>')!r} now")
    return None


def prepare_resume(config: dict, run_dir: Path) -> None:
    """Stop in one sentence unless run_dir holds a checkpoint of this very config."""
    if not (run_dir / CHECKPOINT).exists():
        raise ConfigError(f"Cannot resume {run_dir}: it holds no {CHECKPOINT} (the run stopped "
                          f"before its first checkpoint), so start it again without resume=true.")
    diff = config_difference(read_yaml(run_dir / "config.yaml"), config)
    if diff:
        raise ConfigError(f"Cannot resume {run_dir}: {diff}, so resume it with the settings "
                          f"it was started with (resume=<run dir> reads them from config.yaml).")


def expand_resume(argv: list[str]) -> list[str]:
    """Command line: `resume=<run dir>` is short for `run_dir=<run dir> resume=true`."""
    out = []
    for arg in argv:
        key, _, value = arg.partition("=")
        resume_dir = key == "resume" and value.lower() not in ("", "true", "false")
        out += [f"run_dir={value}", "resume=true"] if resume_dir else [arg]
    return out


def resumed_config(run_dir: Path, composed: dict, overrides: list[str]) -> dict:
    """The config a resumed command-line run trains with: the run's own config.yaml, so the
    original command need not be repeated, with the resume-free settings among `overrides`
    (Hydra's command-line overrides) taken from `composed`. Any other override must agree
    with config.yaml."""
    saved = read_yaml(run_dir / "config.yaml")
    if not saved:
        raise ConfigError(f"Cannot resume {run_dir}: it holds no config.yaml, so it is not the "
                          f"directory of a run of this script.")
    config = json.loads(json.dumps(saved))  # a deep copy
    for key in dict.fromkeys(o.lstrip("+~").split("=", 1)[0] for o in overrides):
        if key.split(".")[0] == "hydra":
            continue
        *parents, leaf = key.split(".")
        src, dst, old = composed, config, saved
        for part in parents:
            src, dst, old = src[part], dst.setdefault(part, {}), (old or {}).get(part)
        if key in RESUME_FREE or key.split(".")[0] in RESUME_FREE:
            dst[leaf] = src[leaf]
        else:
            old = (old or {}).get(leaf, "<unset>")
            diff = config_difference({key: old}, {key: src[leaf]})
            if diff:
                raise ConfigError(f"Cannot resume {run_dir}: {diff}; a resumed run trains with "
                                  f"its config.yaml, so drop that setting from the command line.")
    config["run_dir"], config["resume"] = str(run_dir), True
    return config


def truncate_metrics(path: Path, update: int) -> list[dict]:
    """Keep the metrics rows up to `update` (a run may have logged rows past its last
    checkpoint before it died); returns the kept rows."""
    if not path.exists():
        raise ConfigError(f"Cannot resume: {path} is missing.")
    header, *lines = path.read_text().splitlines(keepends=True)
    if header.strip().split(",") != METRIC_FIELDS:
        raise ConfigError(f"Cannot resume: {path} has other columns than this script writes "
                          f"(an older version made it), so start a new run.")
    col = METRIC_FIELDS.index("update")
    kept = [line for line in lines if int(float(line.split(",")[col])) <= update]
    tmp = path.with_suffix(".tmp")
    tmp.write_text(header + "".join(kept))
    os.replace(tmp, path)
    return read_metrics(path)


def nan_to_none(values):
    return [None if math.isnan(v) else v for v in values]


def run(config: dict, run_dir: Path) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, a checkpoint and the latest params
    every `checkpoint_every` chunks, summary.json and learning_curve.png to run_dir. With
    config['resume'], continue run_dir's interrupted run from its last checkpoint. A Python loop
    drives the seed-vmapped run_chunk (one jitted function, or for host a loop of jitted pieces)."""
    import yaml

    run_dir = Path(run_dir)
    validate(config)
    config = {**config, "env_backend": env_backend(config)}  # config.yaml says which one ran
    resume = bool(config.get("resume"))
    if resume:
        prepare_resume(config, run_dir)
    elif (run_dir / CHECKPOINT).exists():
        raise ConfigError(f"{run_dir} already holds a run's checkpoint; pass resume=true to "
                          f"continue it, or choose another run_dir.")
    run_dir.mkdir(parents=True, exist_ok=True)
    if jax.default_backend() == "cpu":
        print("No GPU found: JAX runs the Q-network on the CPU, which is slow for the Nature CNN; "
              "expect full-size Atari runs to take days (running anyway).")
    elif env_interface(config, env_backend(config)) != "host":
        print(GPU_WARNING)
    if not resume:
        (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    wandb_run = None
    if config["wandb"]["mode"] != "disabled":
        try:
            import wandb
        except ImportError as e:
            raise ConfigError("wandb.mode is not 'disabled' but wandb is not installed; "
                              "pip install 'purejaxql[wandb]' or set wandb.mode=disabled.") from e
        # the run's wandb id is kept in the run directory, so that a resumed run logs on to it
        id_file = run_dir / "wandb_id.txt"
        if not (resume and id_file.exists()):
            id_file.write_text(uuid.uuid4().hex[:12])
        wandb_run = wandb.init(project=config["wandb"]["project"], entity=config["wandb"]["entity"],
                               mode=config["wandb"]["mode"], config=config, dir=str(run_dir),
                               name=f"pqn_{config['env']}_s{config['seed']}",
                               id=id_file.read_text().strip(), resume="allow")
    trainer = make_trainer(config)
    sizes = trainer.sizes
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    state, rows, start, elapsed = None, None, 0, 0.0
    if resume:
        state, meta = load_checkpoint(run_dir, checkpoint_template(trainer, config["seed"]))
        rows = truncate_metrics(run_dir / "metrics.csv", meta["update"])
        start, elapsed = meta["chunks_done"], meta["wall_time"]
        print(f"Resuming {run_dir} after chunk {start}/{sizes['num_chunks']} (update "
              f"{meta['update']}, {count(meta['update'] * sizes['batch'])} env steps); the envs "
              f"start fresh games.")
    logger = RunLogger(config, sizes, run_dir, wandb_run, rows=rows)
    print(f"Compiling ({sizes['num_updates']} updates of {sizes['batch']} env steps, "
          f"{config['num_seeds']} seed(s), {sizes['num_chunks']} logging points)...")
    t = time.time()
    if state is None:
        state = Checkpoint(jax.jit(trainer.init)(config["seed"]), 0)
    # The envs' state lives in envpool's C++ pool and is in no checkpoint: a resumed run resets
    # them here (fresh games; the games in progress at the crash are lost) while the parameters,
    # optimiser states, RNG keys and update counter (epsilon and lr schedules) continue.
    runner = trainer.start(state.ts, state.update)
    run_chunk = trainer.compile(runner)
    print(f"Compiled in {time.time() - t:.0f}s; training.")
    logger.start(elapsed)
    every = config.get("checkpoint_every", 1)
    for chunk in range(start, sizes["num_chunks"]):
        runner, metrics = run_chunk(runner)
        logger(chunk, jax.device_get(metrics))  # raises FloatingPointError on NaN/Inf
        done = chunk + 1
        if done % every == 0 or done == sizes["num_chunks"]:
            update = done * sizes["updates_per_chunk"]
            ts = jax.device_get(runner.ts)
            save_checkpoint(Checkpoint(ts, runner.update), run_dir, done, update,
                            time.time() - logger.t0)
            save_params(ts, config, run_dir, update)
    wall = time.time() - logger.t0
    # per seed, the score of the games that ended in the last logging period that had any
    seeds = [config["seed"] + i for i in range(config["num_seeds"])]
    finals = []
    for seed in seeds:
        scored = [r for r in logger.rows if r["seed"] == seed and not math.isnan(r["eval_return"])]
        finals.append(scored[-1]["eval_return"] if scored else float("nan"))
    mean = float(np.nanmean(finals)) if np.isfinite(finals).any() else float("nan")
    env_steps = sizes["num_updates"] * sizes["batch"]
    env_s = trainer.env_seconds()
    summary = dict(
        algorithm=ALGORITHM, env=config["env"], seeds=seeds, final_eval_return=nan_to_none(finals),
        final_eval_mean=nan_to_none([mean])[0],
        final_human_normalized=nan_to_none([human_normalized(config["env"], f) for f in finals]),
        env_steps=env_steps, train_seconds=wall,
        compile_seconds=logger.t0 + elapsed - t,
        steps_per_second=env_steps * config["num_seeds"] / wall, env_backend=trainer.info.backend,
        env_interface=env_interface(config, trainer.info.backend),
        reward_mismatch_steps=int(sum(r["reward_mismatch"] for r in logger.rows)),
        # host loop: the time inside the envs' step, and its share of this process's training
        env_step_seconds=env_s, env_step_share=None if env_s is None else env_s / (wall - elapsed),
        resumed_at_chunk=start if resume else None,
        device=str(jax.devices()[0].device_kind), backend=jax.default_backend())
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_run(run_dir)
    print(f"Final return {summary['final_eval_mean']} ({len(finals)} seed(s)) after {wall:.0f}s; "
          f"outputs in {run_dir}")
    if wandb_run is not None:
        wandb_run.summary.update(summary)
        wandb_run.finish()
    return summary


# ----------------------------------------------------------------------------------------------
# Using a run directory: evaluation, learning curve
# ----------------------------------------------------------------------------------------------


def load_run(run_dir: Path):
    """A run directory's config, its EnvInfo and network, and the latest parameters per seed:
    [(seed, update, params)] from params_seed<N>.safetensors (written with every checkpoint, so
    an interrupted run's are those of its last checkpoint)."""
    from flax.traverse_util import unflatten_dict
    from safetensors import safe_open

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").exists():
        raise ConfigError(f"{run_dir} is not a run directory of this script (no config.yaml); "
                          f"pass run_dir=<a directory that pqn_atari.py trained in>.")
    config = read_yaml(run_dir / "config.yaml")
    files = sorted(run_dir.glob("params_seed*.safetensors"),
                   key=lambda p: int(p.stem.removeprefix("params_seed")))
    if not files:
        raise ConfigError(f"{run_dir} holds no params_seed<N>.safetensors yet (they are written "
                          f"with every checkpoint).")
    params = []
    for path in files:
        with safe_open(str(path), framework="numpy") as f:
            update = int((f.metadata() or {}).get("update", -1))
            tree = unflatten_dict({tuple(k.split("/")): jnp.asarray(f.get_tensor(k))
                                   for k in f.keys()})
        params.append((int(path.stem.removeprefix("params_seed")), update, tree["q"]))
    info = env_info(config)
    network = QNetwork(info.num_actions, image=len(info.obs_shape) == 3,
                       hidden=tuple(config["alg"]["mlp_hidden"]))
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    return config, info, network, params


EVAL_SEEDS = 1_000_000  # evaluation env seeds start here (training's are below it)


def evaluate_run(run_dir: Path, episodes: int, eps: float = 0.0) -> dict:
    """Whole-game raw scores of the greedy policy (`eps` > 0: epsilon-greedy with that epsilon)
    on `episodes` fresh envs per seed of the run, one game each, in the training's env settings
    (env seeds EVAL_SEEDS + seed * episodes + j, apart from the training's): as in the training
    log, a game is scored with the raw rewards (info["reward"]) until it is over
    (info["terminated"]) or its time limit, so with episodic life it spans every life. (Turning
    episodic life off would also drop envpool's FIRE after a life loss, which a policy trained
    with it never learnt to press: in Breakout it would stall until the time limit.) Mean ± std
    per seed and the human-normalised score, written to eval.json."""
    if not (isinstance(episodes, int) and episodes > 0):
        raise ConfigError(f"eval.episodes must be a positive integer, got {episodes!r}.")
    if not (isinstance(eps, (int, float)) and 0.0 <= eps <= 1.0):
        raise ConfigError(f"eval.epsilon must lie in [0, 1], got {eps!r}.")
    config, info, network, params = load_run(run_dir)
    act = jax.jit(lambda p, obs, key: eps_greedy(key, network.apply(p, obs), eps))
    per_seed = []
    for seed, update, q_params in params:
        env = make_envs(config, info, [EVAL_SEEDS + seed * episodes + j for j in range(episodes)])
        obs, _ = env.reset()
        key = jax.random.PRNGKey(seed)
        score, steps = np.zeros(episodes), np.zeros(episodes, int)
        finished = np.zeros(episodes, bool)
        while not finished.all():  # the time limit (27000 agent steps for Atari) ends it
            key, k_act = jax.random.split(key)
            action = np.asarray(act(q_params, obs, k_act))
            obs, reward, term, trunc, out = env.step(action)
            # later games of a finished env are ignored
            score += np.where(finished, 0.0, out.get("reward", reward))
            steps += ~finished
            finished |= out.get("terminated", term).astype(bool) | trunc
        env.close()
        hns = human_normalized(config["env"], float(score.mean()))
        per_seed.append(dict(seed=seed, update=update, mean=float(score.mean()),
                             std=float(score.std()), human_normalized=nan_to_none([hns])[0],
                             returns=score.tolist(), steps=steps.tolist()))
        print(f"[{config['env']}] seed {seed}: score {score.mean():.1f} ± {score.std():.1f} over "
              f"{episodes} games" + ("" if math.isnan(hns) else f" (human-normalised {hns:.2f})"))
    means = np.array([r["mean"] for r in per_seed])
    hns = human_normalized(config["env"], float(means.mean()))
    result = dict(env=config["env"], episodes=episodes, epsilon=eps, env_kwargs=info.kwargs,
                  env_backend=info.backend,
                  mean=float(means.mean()), std_over_seeds=float(means.std()),
                  human_normalized=nan_to_none([hns])[0], seeds=per_seed)
    (Path(run_dir) / "eval.json").write_text(json.dumps(result, indent=2))
    print(f"Mean over {len(per_seed)} seed(s): {result['mean']:.1f} ± "
          f"{result['std_over_seeds']:.1f}; written to {Path(run_dir) / 'eval.json'}")
    return result


def plot_run(run_dir: Path) -> Path:
    """learning_curve.png: return (raw score of the training games that ended in each logging
    period) vs env steps and vs wall-clock, each seed and the mean."""
    from matplotlib.figure import Figure

    run_dir = Path(run_dir)
    if not (run_dir / "metrics.csv").exists():
        raise ConfigError(f"{run_dir} holds no metrics.csv to plot.")
    rows = read_metrics(run_dir / "metrics.csv")
    if not rows:
        raise ConfigError(f"{run_dir / 'metrics.csv'} has no rows yet.")
    seeds = sorted({r["seed"] for r in rows})
    scored = [r for r in rows if not math.isnan(r["eval_return"])]  # periods where games ended
    updates = sorted({r["update"] for r in scored})
    table = {(r["seed"], r["update"]): r for r in scored}
    fig = Figure(figsize=(11, 4), layout="constrained")
    for ax, x_key, label in zip(fig.subplots(1, 2), ("env_steps", "wall_time"),
                                ("env steps (per seed)", "wall-clock seconds")):
        for seed in seeds:
            mine = [table[(seed, u)] for u in updates if (seed, u) in table]
            ax.plot([r[x_key] for r in mine], [r["eval_return"] for r in mine], lw=0.8,
                    alpha=0.5, label=f"seed {seed}")
        full = [u for u in updates if all((s, u) in table for s in seeds)]
        ax.plot([table[(seeds[0], u)][x_key] for u in full],
                [np.mean([table[(s, u)]["eval_return"] for s in seeds]) for u in full],
                color="black", lw=2, label="mean")
        ax.set(xlabel=label, ylabel="return (raw game score)")
        ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    task = read_yaml(run_dir / "config.yaml").get("env", run_dir.name)
    fig.suptitle(f"{task}: epsilon-greedy training games, {len(seeds)} seed(s)")
    path = run_dir / "learning_curve.png"
    fig.savefig(path, dpi=110)
    return path


def config_from_hydra(cfg) -> dict:
    from omegaconf import OmegaConf

    config = OmegaConf.to_container(cfg, resolve=True)
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


MODES = ("train", "eval", "plot")

if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="pqn_atari")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        config = config_from_hydra(cfg)
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        mode = config["mode"]
        try:
            if mode == "train":
                config["run_dir"] = str(run_dir)
                if config["resume"]:
                    config = resumed_config(run_dir, config, HydraConfig.get().overrides.task)
                validate(config)
                check_env_name(config["env"], env_backend(config))
                run(config, run_dir)
            elif mode == "eval":
                evaluate_run(run_dir, config["eval"]["episodes"], config["eval"]["epsilon"])
            elif mode == "plot":
                print(f"Wrote {plot_run(run_dir)}")
            else:
                raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}.")
        except (ConfigError, FloatingPointError) as e:
            raise SystemExit(str(e)) from None

    sys.argv[1:] = expand_resume(sys.argv[1:])
    main()
