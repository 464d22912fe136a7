"""Actor-critic PQN for continuous control on MuJoCo Playground (MJX).

PQN (Gallici et al., 2025) is online Q-learning with Q(lambda) targets over short rollouts from
thousands of parallel environments, LayerNorm in every network, several epochs of minibatch
updates per rollout, and no replay buffer or target network. For continuous actions a
deterministic actor pi(s) is trained jointly with the critic Q(s, a), DDPG-style:

  explore   a_t = clip(pi(s_t) + N(0, sigma_t^2)),   sigma_t decays linearly
  critic    Huber(Q(s_t, a_t), G_t^lambda)             G^lambda from a backward recursion
  actor     -Q(s_t, pi(s_t)) + beta * max(0, |pi(s_t) - a~_t| - tau)^2
            with a~_t the noise-free action recorded when s_t was collected.

The file reads top to bottom: presets and validation, networks, running normalisers, the
environment wrapper (auto-reset that keeps the true final observation), Q(lambda) targets,
losses, `make_trainer` (`init`, and `run_chunk`: one evaluation chunk as a lax.scan over updates,
inside it the rollout scan, the target scan and epochs x minibatches scans, vmapped over seeds),
logging and checkpoints, `run` (a Python loop over chunks that checkpoints between them and can
resume), the modes that use a run directory (eval, video, ONNX export, learning curve) and `main`.

Several devices (`parallel.mode`): `data` splits every seed's envs over the devices with
shard_map; each device rolls out and computes targets for its envs, and gradients and the
normaliser statistics are averaged across devices, so all hold identical parameters and the
result equals a one-device run of the same global batch. `seeds` places the vmapped seeds on
different devices instead. One device runs the same code on a one-device mesh.

    python purejaxql/pqn_playground.py env=CheetahRun
    python purejaxql/pqn_playground.py env=WalkerRun num_seeds=5
    python purejaxql/pqn_playground.py -m env=CheetahRun,HopperHop seed=0,1,2
    python purejaxql/pqn_playground.py resume=runs/x       # continue a crashed run
    python purejaxql/pqn_playground.py mode=eval|video|export|plot run_dir=runs/x
"""

import csv
import json
import math
import os
import sys
import time
import uuid
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, PartitionSpec as P

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config" / "playground"
AXIS = "devices"  # the mesh axis the envs (parallel.mode=data) or the seeds (=seeds) are split over


class ConfigError(ValueError):
    """A bad setting, reported in one sentence before anything is compiled."""


# ----------------------------------------------------------------------------------------------
# Environments, presets and validation
# ----------------------------------------------------------------------------------------------


def playground_domains() -> dict:
    """Task name -> domain ('dm_control', 'locomotion' or 'manipulation')."""
    from mujoco_playground._src import dm_control_suite, locomotion, manipulation

    domains = {name: "dm_control" for name in dm_control_suite.ALL_ENVS}
    domains.update({name: "locomotion" for name in locomotion.ALL_ENVS})
    domains.update({name: "manipulation" for name in manipulation.ALL_ENVS})
    return domains


def check_env_name(name: str, valid: Sequence[str]) -> None:
    if name not in valid:
        raise ConfigError(
            f"Unknown env '{name}'; valid names are: {', '.join(sorted(valid))}."
        )


def validate(config: dict) -> None:
    """Fail fast, in one sentence per problem, on settings that cannot train."""
    alg = config["alg"]
    for key in ("num_envs", "num_steps", "num_epochs", "num_minibatches", "num_critics",
                "num_eval_envs", "total_timesteps"):
        if not (isinstance(alg[key], (int, float)) and alg[key] > 0):
            raise ConfigError(f"alg.{key} must be a positive number, got {alg[key]!r}.")
    for key in ("num_seeds", "num_evals", "checkpoint_every"):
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
    if alg["bootstrap"] not in ("greedy", "executed"):
        raise ConfigError(f"alg.bootstrap must be 'greedy' or 'executed', got {alg['bootstrap']!r}.")
    if alg["truncation"] not in ("bootstrap", "terminal"):
        raise ConfigError(
            f"alg.truncation must be 'bootstrap' or 'terminal', got {alg['truncation']!r}."
        )
    if not 0.0 < alg["sigma_decay_fraction"] <= 1.0:
        raise ConfigError("alg.sigma_decay_fraction must lie in (0, 1].")
    if config["parallel"]["mode"] not in ("data", "seeds"):
        raise ConfigError(
            f"parallel.mode must be 'data' or 'seeds', got {config['parallel']['mode']!r}."
        )


def select_devices(config: dict) -> list:
    """The devices to train on (parallel.num_devices of them, all if null), checked against the
    sizes they must divide, in one sentence, before anything is compiled."""
    par, alg = config["parallel"], config["alg"]
    available = jax.devices()
    n = len(available) if par["num_devices"] is None else par["num_devices"]
    if not (isinstance(n, int) and 1 <= n <= len(available)):
        raise ConfigError(f"parallel.num_devices = {n!r} but {len(available)} device(s) are "
                          f"available; pick 1..{len(available)} or null for all.")
    if par["mode"] == "seeds" and config["num_seeds"] % n:
        raise ConfigError(f"parallel.mode=seeds needs num_seeds ({config['num_seeds']}) divisible "
                          f"by the {n} devices; change num_seeds or parallel.num_devices.")
    if par["mode"] == "data":
        local_batch = alg["num_envs"] * alg["num_steps"] // n
        for what, size in (("alg.num_envs", alg["num_envs"]),
                           ("alg.num_eval_envs", alg["num_eval_envs"])):
            if size % n:
                raise ConfigError(f"parallel.mode=data splits the envs over {n} devices, so {what} "
                                  f"({size}) must be divisible by {n}.")
        if local_batch % alg["num_minibatches"]:
            raise ConfigError(
                f"parallel.mode=data with {n} devices gives each device {local_batch} env steps "
                f"per update, not divisible by alg.num_minibatches = {alg['num_minibatches']}.")
    return available[:n]


class EnvSplit(NamedTuple):
    """Which envs of a global batch of `size * count` this device holds: the slice
    [i * size, (i + 1) * size) on device i of the mesh axis AXIS (all of them when count == 1).
    Random draws are made for the global batch and then sliced, so an env's noise and resets do
    not depend on how the envs are split over devices."""

    size: int  # envs on this device
    count: int = 1  # devices the envs are split over

    @property
    def total(self) -> int:
        return self.size * self.count

    def local(self, x, axis: int = 0):
        if self.count == 1:
            return x
        start = jax.lax.axis_index(AXIS) * self.size
        return jax.lax.dynamic_slice_in_dim(x, start, self.size, axis)

    def device_key(self, rng):  # a different key on each device holding part of the envs
        return rng if self.count == 1 else jax.random.fold_in(rng, jax.lax.axis_index(AXIS))


def check_menagerie(env_name: str, domain: str, menagerie_path) -> None:
    """Locomotion/manipulation assets come from mujoco_menagerie, which Playground would try to
    `git clone` (and fail offline). Point Playground at a local copy or stop with a clear message."""
    if domain == "dm_control":
        return
    from mujoco_playground._src import mjx_env

    if menagerie_path:
        mjx_env.MENAGERIE_PATH = Path(menagerie_path).expanduser().resolve()
    if not Path(mjx_env.MENAGERIE_PATH).exists():
        raise ConfigError(
            f"Task '{env_name}' needs the mujoco_menagerie robot assets, which were not found at "
            f"{mjx_env.MENAGERIE_PATH}; clone https://github.com/google-deepmind/mujoco_menagerie "
            f"and pass env.menagerie_path=/path/to/mujoco_menagerie."
        )


def resolve_impl(impl: str) -> str:
    """Use MuJoCo Warp when it can run here, otherwise fall back to pure-JAX MJX with one line."""
    if impl != "warp":
        return impl
    try:
        import warp  # noqa: F401
    except Exception as e:  # ImportError, or a broken CUDA install inside warp
        print(f"env.impl=warp is unavailable ({type(e).__name__}: {e}); using env.impl=jax.")
        return "jax"
    return "warp"


def load_playground(env_cfg: dict, domain: str):
    """Build the Playground env and its domain randomiser (None where the task has none)."""
    from mujoco_playground import registry

    check_menagerie(env_cfg["name"], domain, env_cfg.get("menagerie_path"))
    cfg = registry.get_default_config(env_cfg["name"])
    cfg.impl = resolve_impl(env_cfg["impl"])
    for key, value in (env_cfg.get("overrides") or {}).items():
        cfg[key] = value
    if cfg.get("action_repeat", 1) != 1:
        raise ConfigError(f"Task '{env_cfg['name']}' uses action_repeat != 1, which is not supported.")
    env = registry.load(env_cfg["name"], config=cfg)
    if cfg.impl == "warp":  # MuJoCo Warp prints from inside kernels whenever the (deliberately
        # small) solver iteration budget of Playground's configs is used up: silence that.
        model = env.unwrapped._mjx_model
        quiet = model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=0))
        env.unwrapped._mjx_model = model.replace(opt=quiet)
    randomizer = registry.get_domain_randomizer(env_cfg["name"]) if env_cfg["randomize"] else None
    return env, int(cfg.episode_length), randomizer


# ----------------------------------------------------------------------------------------------
# Networks: LayerNorm + ReLU after every hidden layer
# ----------------------------------------------------------------------------------------------


class MLP(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.LayerNorm()(nn.Dense(width)(x)))
        return x


class Actor(nn.Module):
    """Deterministic policy; tanh output scaled to the action bounds [low, high]."""

    hidden: Sequence[int]
    action_dim: int
    low: float = -1.0
    high: float = 1.0

    @nn.compact
    def __call__(self, obs):
        x = jnp.tanh(nn.Dense(self.action_dim)(MLP(self.hidden)(obs)))
        return self.low + (x + 1.0) * 0.5 * (self.high - self.low)


class Critic(nn.Module):
    """Q(s, a) with the action concatenated at the input."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs, action):
        x = MLP(self.hidden)(jnp.concatenate([obs, action], axis=-1))
        return nn.Dense(1)(x)[..., 0]


class CriticEnsemble(nn.Module):
    """K independent critics, returned stacked on a leading axis; their mean is the estimate."""

    hidden: Sequence[int]
    num_critics: int

    @nn.compact
    def __call__(self, obs, action):
        ensemble = nn.vmap(
            Critic, variable_axes={"params": 0}, split_rngs={"params": True},
            in_axes=None, out_axes=0, axis_size=self.num_critics,
        )
        return ensemble(self.hidden)(obs, action)


# ----------------------------------------------------------------------------------------------
# Running mean / variance (observation and reward normalisation)
# ----------------------------------------------------------------------------------------------


class RunningStats(NamedTuple):
    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_stats(shape) -> RunningStats:
    return RunningStats(jnp.zeros(shape), jnp.ones(shape), jnp.asarray(1e-4))


def update_stats(stats: RunningStats, x: jax.Array, across=lambda v: v, copies: int = 1
                 ) -> RunningStats:
    """Merge a batch (leading axes flattened) into the running moments (Chan et al.).
    Data-parallel, x is one of `copies` equal-sized parts of the batch and `across` averages
    over the parts (a pmean), so every device gets the moments of the whole batch."""
    x = x.reshape((-1,) + stats.mean.shape)
    n = x.shape[0] * copies
    batch_mean = across(x.mean(0))
    batch_var = across(((x - batch_mean) ** 2).mean(0))
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + batch_var * n + delta**2 * stats.count * n / total
    return RunningStats(mean, m2 / total, total)


def normalize(stats: RunningStats, x: jax.Array, clip: float = 10.0) -> jax.Array:
    return jnp.clip((x - stats.mean) / jnp.sqrt(stats.var + 1e-8), -clip, clip)


# ----------------------------------------------------------------------------------------------
# Vectorised environment with auto-reset that keeps the true final observation
# ----------------------------------------------------------------------------------------------
# Playground's own training wrapper overwrites the observation of a finished episode with the
# reset observation, which makes bootstrapping through time limits impossible. This wrapper
# returns both: `obs` (what the agent acts on next) and `next_obs` (the true s_{t+1}).


class EnvState(NamedTuple):
    inner: Any  # the environment's own (batched) state
    first: Any  # the start state each env returns to when its episode ends
    steps: jax.Array  # steps taken in the current episode
    ep_return: jax.Array  # undiscounted return of the current episode
    rng: jax.Array
    model_keys: Any = None  # with a domain randomiser: each env's randomised-model key


class Step(NamedTuple):
    obs: dict  # observation to act on next (reset observation where the episode ended)
    next_obs: dict  # true s_{t+1}, also where the episode ended
    reward: jax.Array
    terminated: jax.Array  # the episode ended in a terminal state (no bootstrap)
    truncated: jax.Array  # the episode hit its time limit (bootstrap from next_obs)
    episode_return: jax.Array  # return of the episode that just ended (0 elsewhere)


def split_obs(obs, actor_key: str, critic_key: str) -> dict:
    """{'actor': x} for flat observations, {'actor': x, 'critic': y} for dict observations."""
    if isinstance(obs, dict):
        return {"actor": obs[actor_key], "critic": obs[critic_key]}
    return {"actor": obs}


def critic_input(obs: dict) -> jax.Array:
    return obs.get("critic", obs["actor"])


def randomizer_key(seed_key: jax.Array) -> jax.Array:
    """A seed's domain-randomiser key: its own stream, apart from the seed's training key
    (PRNGKey(seed + i), see seed_keys) and what that is split into. Each seed of a run thus
    trains on its own randomised models."""
    return jax.random.fold_in(seed_key, 0x5EED)


class VecEnv:
    """Batched reset/step over `num_envs` copies of a Playground-style env (reset(rng) and
    step(state, action), states with .obs/.reward/.done/.data). Resets go to a cached start
    state per env, as Playground's own training wrapper does, or to a fresh one if full_reset.
    With `split` (data-parallel), this device's part of `split.total` envs. With a domain
    `randomizer`, every env has its own randomised model, drawn from the key given to reset
    and kept in the EnvState (model_keys)."""

    def __init__(self, env, num_envs, episode_length, actor_key="state",
                 critic_key="privileged_state", randomizer=None, full_reset=False,
                 split: EnvSplit | None = None):
        self.split = split or EnvSplit(num_envs)
        self.env, self.num_envs, self.episode_length = env, self.split.size, episode_length
        self.keys, self.full_reset = (actor_key, critic_key), full_reset
        self.randomizer = randomizer

    def _vmapped(self, model_keys):
        """Batched reset and step; with a randomiser, over this device's randomised models
        (built where they are used, so that each device builds only its own)."""
        if self.randomizer is None:
            return jax.vmap(self.env.reset), jax.vmap(self.env.step)
        from mujoco_playground._src.wrapper import BraxDomainRandomizationVmapWrapper

        dr_env = BraxDomainRandomizationVmapWrapper(self.env, partial(self.randomizer, rng=model_keys))
        return dr_env.reset, dr_env.step

    def _reset(self, keys, model_keys):
        return self._vmapped(model_keys)[0](keys)

    def _step(self, state, action):
        return self._vmapped(state.model_keys)[1](state.inner, action)

    def env_keys(self, rng):  # one key per env of the global batch, this device's slice
        return self.split.local(jax.random.split(rng, self.split.total))

    def obs(self, state: EnvState) -> dict:
        return split_obs(state.inner.obs, *self.keys)

    def reset(self, rng, model_rng=None) -> EnvState:
        """Start every env; `model_rng` (needed with a randomiser) draws the envs' models."""
        if (self.randomizer is None) != (model_rng is None):
            raise ValueError("VecEnv.reset takes model_rng exactly when the env has a randomizer")
        model_keys = None if model_rng is None else self.env_keys(model_rng)
        rng, key = jax.random.split(rng)
        inner = self._reset(self.env_keys(key), model_keys)
        zeros = jnp.zeros(self.num_envs)
        return EnvState(inner, inner, zeros.astype(jnp.int32), zeros, rng, model_keys)

    def step(self, state: EnvState, action) -> tuple[EnvState, Step]:
        nxt = self._step(state, action)
        steps = state.steps + 1
        terminated = nxt.done.astype(bool)
        truncated = (steps >= self.episode_length) & ~terminated
        done = terminated | truncated
        ep_return = state.ep_return + nxt.reward
        rng = state.rng
        if self.full_reset:
            rng, key = jax.random.split(rng)
            restart = self._reset(self.env_keys(key), state.model_keys)
        else:  # like Playground: reset physics and observation, keep the env's info
            restart = state.first.replace(info=nxt.info, metrics=nxt.metrics)

        def where_done(a, b):
            if a.ndim == 0 or a.shape[0] != self.num_envs:  # e.g. MuJoCo Warp's shared buffers
                return b
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        inner = jax.tree.map(where_done, restart, nxt)
        new_state = EnvState(inner, state.first, jnp.where(done, 0, steps),
                             jnp.where(done, 0.0, ep_return), rng, state.model_keys)
        out = Step(split_obs(inner.obs, *self.keys), split_obs(nxt.obs, *self.keys),
                   nxt.reward, terminated, truncated, jnp.where(done, ep_return, 0.0))
        return new_state, out


# ----------------------------------------------------------------------------------------------
# Q(lambda) targets
# ----------------------------------------------------------------------------------------------


def q_lambda_targets(rewards, next_values, terminated, done, gamma, lam):
    """Peng's Q(lambda) returns over a rollout, all arrays [T, N]:

        G_t = r_t + gamma * (1 - term_t) * [(1 - lam_t) * V(s'_t) + lam_t * G_{t+1}]

    V(s'_t) is the bootstrap value of the true next state s'_t. The trace is cut (lam_t = 0)
    where the episode ended (s_{t+1} belongs to a new episode) and at the last step (no G_T),
    so target T-1 bootstraps from V(s'_{T-1}) and target T-2 mixes V(s'_{T-2}) with G_{T-1}.
    """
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


def executed_next_actions(actions, fresh, done):
    """a'_t for the 'executed' bootstrap: the action taken at t+1 where s'_t = s_{t+1}; where the
    episode ended (s'_t is a final state nobody acted in) and at the last step (a_T is not yet
    taken), a fresh sample `fresh` of the exploration policy at s'_t. All arrays [T, N, ...]."""
    following = jnp.concatenate([actions[1:], fresh[-1:]], axis=0)
    return jnp.where(done[..., None], fresh, following)


# ----------------------------------------------------------------------------------------------
# Losses and schedules
# ----------------------------------------------------------------------------------------------


def huber(x, delta: float = 1.0):
    abs_x = jnp.abs(x)
    return jnp.where(abs_x < delta, 0.5 * x**2, delta * (abs_x - 0.5 * delta))


def action_penalty(action, ref_action, tau, scale=1.0):
    """max(0, |a - a~| - tau)^2 per action dimension (in units of the [-1, 1] action range),
    averaged over dimensions; one value per sample."""
    excess = jnp.maximum(jnp.abs(action - ref_action) / scale - tau, 0.0)
    return (excess**2).mean(-1)


def critic_loss(critic, params, critic_obs, action, target):
    """Huber loss of every ensemble member to the same Q(lambda) targets, summed over members."""
    q = critic.apply(params, critic_obs, action)  # [K, B]
    return huber(q - target).mean(-1).sum(), q.mean()


def actor_loss(actor, critic, params, critic_params, actor_obs, critic_obs, ref_action, beta, tau,
               scale):
    """-Q(s, pi(s)) (ensemble mean) + beta * penalty on moving away from the collected a~."""
    action = actor.apply(params, actor_obs)
    q = critic.apply(critic_params, critic_obs, action).mean(0)
    penalty = action_penalty(action, ref_action, tau, scale)
    return (-q + beta * penalty).mean(), penalty.mean()


def noise_std(progress, start, end, decay_fraction):
    """Exploration sigma, linear from start to end over the first decay_fraction of training."""
    return start + (end - start) * jnp.clip(progress / decay_fraction, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


class TrainState(NamedTuple):
    actor_params: Any
    critic_params: Any
    actor_opt: Any
    critic_opt: Any
    obs_stats: dict  # RunningStats per observation stream ('actor', and 'critic' if separate)
    reward_stats: RunningStats  # of the discounted return, for reward normalisation
    disc_return: jax.Array  # running discounted return per env
    env_state: EnvState
    update: jax.Array
    rng: jax.Array


class Transition(NamedTuple):
    obs: dict
    action: jax.Array  # executed (noisy, clipped) action
    det_action: jax.Array  # noise-free pi(s) at collection time: the penalty's a~
    reward: jax.Array
    disc_return: jax.Array
    next_obs: dict
    terminated: jax.Array
    truncated: jax.Array
    episode_return: jax.Array


def schedule_sizes(config: dict) -> dict:
    """Updates, evaluation chunks and batch sizes implied by the config."""
    alg = config["alg"]
    batch = alg["num_envs"] * alg["num_steps"]
    num_updates = int(alg["total_timesteps"]) // batch
    num_chunks = min(config["num_evals"], num_updates)
    updates_per_chunk = num_updates // num_chunks
    return dict(batch=batch, minibatch=batch // alg["num_minibatches"], num_chunks=num_chunks,
                updates_per_chunk=updates_per_chunk, num_updates=num_chunks * updates_per_chunk)


class Trainer(NamedTuple):
    """What `make_trainer` builds. All TrainStates hold every seed (leading axis `num_seeds`)."""

    sizes: dict  # schedule_sizes(config)
    init: Callable  # init(seed) -> TrainState of seeds seed, seed+1, ...
    run_chunk: Callable  # run_chunk(ts) -> (ts, metrics per seed): one evaluation chunk
    train: Callable  # train(seed) -> (final ts, metrics [chunks, seeds]): every chunk in one scan
    policy: Callable  # policy(actor_params, obs_stats, obs) -> deterministic action (one seed)
    evaluate: Callable  # evaluate(actor_params, obs_stats, rng, n) -> n episode returns (one seed)
    vec_env: Callable  # vec_env(n) -> VecEnv of n nominal (not randomised) envs
    env: Any  # the single-env task (Playground env, or the env passed in)
    actor: nn.Module


def seed_keys(seed, num_seeds: int):
    """One PRNG key per vmapped seed. Seed i of a `num_seeds` run is labelled `seed + i` in the
    metrics and trains from PRNGKey(seed + i), exactly as the single run `seed=seed+i` does."""
    if jnp.ndim(seed) != 0 or not jnp.issubdtype(jnp.result_type(seed), jnp.integer):
        # a PRNG key (as purejaxrl's train takes) would broadcast into extra seeds unnoticed
        raise TypeError(f"train(seed) takes one integer seed, e.g. train(0), but got a "
                        f"{jnp.result_type(seed)}{list(jnp.shape(seed))} value (the PRNG keys are "
                        f"made inside, one per seed).")
    return jax.vmap(jax.random.PRNGKey)(seed + jnp.arange(num_seeds))


def make_trainer(config: dict, env=None, episode_length=None, log_fn: Callable | None = None):
    """Build the jit-able pieces of training (see Trainer). `run` drives `init` and `run_chunk`
    from a Python loop over chunks (checkpointing between them); `train` runs every chunk inside
    one `lax.scan`, calling `log_fn(chunk, metrics)` on the host after each, for tests and
    benchmarks. Both give the same chunks from the same state.

    `env` (with `episode_length`) replaces the Playground task, for tests and custom tasks; it
    needs reset(rng)/step(state, action) on single envs and states with .obs/.reward/.done/.data
    like Playground's.
    """
    validate(config)
    alg, env_cfg = config["alg"], config["env"]
    randomizer = None
    if env is None:
        domains = playground_domains()
        check_env_name(env_cfg["name"], domains)
        env, episode_length, randomizer = load_playground(env_cfg, domains[env_cfg["name"]])
    sizes = schedule_sizes(config)
    num_envs, num_steps = alg["num_envs"], alg["num_steps"]
    obs_keys = (env_cfg["actor_obs_key"], env_cfg["critic_obs_key"])
    low, high = float(alg["action_low"]), float(alg["action_high"])
    action_scale = (high - low) / 2.0
    action_dim = env.action_size

    # Devices: a 1-D mesh. parallel.mode=data splits each seed's envs over it (EnvSplit) and
    # averages gradients and statistics over the devices; parallel.mode=seeds splits the seeds.
    devices = select_devices(config)
    mesh = Mesh(np.array(devices), (AXIS,))
    split_envs = config["parallel"]["mode"] == "data"
    n_split = len(devices) if split_envs else 1
    split = EnvSplit(num_envs // n_split, n_split)
    eval_split = EnvSplit(alg["num_eval_envs"] // n_split, n_split)
    local_batch = sizes["batch"] // n_split
    train_env = VecEnv(env, num_envs, episode_length, *obs_keys, randomizer=randomizer,
                       full_reset=env_cfg["full_reset"], split=split)

    def across_devices(x, op=jax.lax.pmean):  # data-parallel: combine the devices' envs
        return op(x, AXIS) if split_envs else x

    stats_update = partial(update_stats, across=across_devices, copies=n_split)

    def vec_env(n, env_split=None):
        return VecEnv(env, n, episode_length, *obs_keys, split=env_split)

    actor = Actor(tuple(alg["actor_hidden"]), action_dim, low, high)
    critic = CriticEnsemble(tuple(alg["critic_hidden"]), alg["num_critics"])
    grad_steps = sizes["num_updates"] * alg["num_epochs"] * alg["num_minibatches"]
    lr = optax.linear_schedule(alg["lr_start"], alg["lr_end"], grad_steps)

    def optimiser():
        return optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.radam(lr))

    actor_tx, critic_tx = optimiser(), optimiser()
    gamma, lam = alg["gamma"], alg["lam"]

    def norm_obs(stats, obs):
        if not alg["normalize_obs"]:
            return obs
        return {k: normalize(stats[k], v) for k, v in obs.items()}

    def policy(params, stats, obs):
        return actor.apply(params, norm_obs(stats, obs)["actor"])

    def q_value(params, stats, obs, action):  # ensemble mean
        return critic.apply(params, critic_input(norm_obs(stats, obs)), action).mean(0)

    def explore(rng, det_action, sigma, env_axis=0):
        """Gaussian exploration around det_action, whose axis env_axis runs over this device's
        envs: the noise is drawn for the global env batch and sliced (see EnvSplit)."""
        shape = list(det_action.shape)
        shape[env_axis] = split.total
        noise = split.local(jax.random.normal(rng, tuple(shape)), env_axis)
        return jnp.clip(det_action + sigma * action_scale * noise, low, high)

    def init_seed(seed_key) -> TrainState:
        rng, k_actor, k_critic, k_env = jax.random.split(seed_key, 4)
        env_state = train_env.reset(k_env, None if randomizer is None else randomizer_key(seed_key))
        obs = jax.tree.map(lambda x: x[0], train_env.obs(env_state))
        actor_params = actor.init(k_actor, obs["actor"])
        critic_params = critic.init(k_critic, critic_input(obs), jnp.zeros(action_dim))
        return TrainState(
            actor_params, critic_params, actor_tx.init(actor_params), critic_tx.init(critic_params),
            {k: init_stats(v.shape) for k, v in obs.items()}, init_stats(()),
            jnp.zeros(split.size), env_state, jnp.asarray(0), rng,
        )

    def update_step(ts: TrainState, _):
        progress = ts.update / sizes["num_updates"]
        sigma = noise_std(progress, alg["sigma_start"], alg["sigma_end"], alg["sigma_decay_fraction"])

        # 1. Rollout: num_steps steps in num_envs envs with the exploration policy.
        def env_step(carry, rng):
            env_state, disc_return = carry
            obs = train_env.obs(env_state)
            det_action = policy(ts.actor_params, ts.obs_stats, obs)
            action = explore(rng, det_action, sigma)
            env_state, out = train_env.step(env_state, action)
            disc_return = disc_return * gamma + out.reward
            transition = Transition(obs, action, det_action, out.reward, disc_return,
                                    out.next_obs, out.terminated, out.truncated, out.episode_return)
            done = out.terminated | out.truncated
            return (env_state, jnp.where(done, 0.0, disc_return)), transition

        rng, k_roll, k_boot, k_perm = jax.random.split(ts.rng, 4)
        (env_state, disc_return), traj = jax.lax.scan(
            env_step, (ts.env_state, ts.disc_return), jax.random.split(k_roll, num_steps)
        )

        # 2. Normaliser statistics absorb the new data; the update uses the new statistics.
        obs_stats = jax.tree.map(stats_update, ts.obs_stats, traj.obs,
                                 is_leaf=lambda x: isinstance(x, RunningStats))
        reward_stats = stats_update(ts.reward_stats, traj.disc_return)
        rewards, done = traj.reward, traj.terminated | traj.truncated
        if alg["normalize_reward"]:
            rewards = rewards / jnp.sqrt(reward_stats.var + 1e-8)

        # 3. Q(lambda) targets with the current critic, computed once per rollout.
        if alg["bootstrap"] == "greedy":  # V(s') = Q(s', pi(s'))
            boot_action = policy(ts.actor_params, obs_stats, traj.next_obs)
        else:  # V(s') = Q(s', a'): the action executed next, or a fresh exploration sample
            fresh = explore(k_boot, policy(ts.actor_params, obs_stats, traj.next_obs), sigma, 1)
            boot_action = executed_next_actions(traj.action, fresh, done)
        next_values = q_value(ts.critic_params, obs_stats, traj.next_obs, boot_action)
        terminal = done if alg["truncation"] == "terminal" else traj.terminated
        targets = q_lambda_targets(rewards, next_values, terminal, done, gamma, lam)

        # 4. Several epochs of minibatch updates of critic, then actor. Data-parallel: each device
        # shuffles its own envs' steps, and the mean of the devices' gradients (equal-sized
        # minibatches) is the gradient of the global minibatch.
        def minibatch_step(carry, mb):
            actor_params, critic_params, actor_opt, critic_opt = carry
            obs = norm_obs(obs_stats, mb["obs"])
            (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, argnums=1, has_aux=True)(
                critic, critic_params, critic_input(obs), mb["action"], mb["target"])
            (c_loss, q_mean), grads = across_devices(((c_loss, q_mean), grads))
            upd, critic_opt = critic_tx.update(grads, critic_opt, critic_params)
            critic_params = optax.apply_updates(critic_params, upd)
            (a_loss, pen), grads = jax.value_and_grad(actor_loss, argnums=2, has_aux=True)(
                actor, critic, actor_params, critic_params, obs["actor"], critic_input(obs),
                mb["det_action"], alg["penalty_beta"], alg["penalty_tau"], action_scale)
            (a_loss, pen), grads = across_devices(((a_loss, pen), grads))
            upd, actor_opt = actor_tx.update(grads, actor_opt, actor_params)
            actor_params = optax.apply_updates(actor_params, upd)
            return (actor_params, critic_params, actor_opt, critic_opt), (c_loss, a_loss, pen, q_mean)

        batch = {"obs": traj.obs, "action": traj.action, "det_action": traj.det_action,
                 "target": targets}
        batch = jax.tree.map(lambda x: x.reshape((local_batch,) + x.shape[2:]), batch)

        def epoch(carry, rng):
            perm = jax.random.permutation(split.device_key(rng), local_batch)
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((alg["num_minibatches"], -1) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, mbs)

        carry = (ts.actor_params, ts.critic_params, ts.actor_opt, ts.critic_opt)
        carry, (c_loss, a_loss, pen, q_mean) = jax.lax.scan(
            epoch, carry, jax.random.split(k_perm, alg["num_epochs"]))

        metrics = dict(critic_loss=c_loss.mean(), actor_loss=a_loss.mean(), penalty=pen.mean(),
                       q_mean=q_mean.mean(), target_mean=across_devices(targets.mean()),
                       sigma=sigma, episodes=across_devices(done.sum(), jax.lax.psum),
                       return_sum=across_devices(traj.episode_return.sum(), jax.lax.psum))
        ts = TrainState(*carry, obs_stats, reward_stats, disc_return, env_state, ts.update + 1, rng)
        return ts, metrics

    def evaluate(actor_params, obs_stats, rng, num_episodes=alg["num_eval_envs"], env_split=None):
        """Undiscounted return of one episode of the deterministic policy in each of
        `num_episodes` envs (this device's part of them with `env_split`)."""
        eval_env = vec_env(num_episodes, env_split)
        num_episodes = eval_env.num_envs

        def step(carry, _):
            env_state, ret, alive = carry
            action = policy(actor_params, obs_stats, eval_env.obs(env_state))
            env_state, out = eval_env.step(env_state, action)
            ret = ret + alive * out.reward
            alive = alive * ~(out.terminated | out.truncated)
            return (env_state, ret, alive), None

        carry = (eval_env.reset(rng), jnp.zeros(num_episodes), jnp.ones(num_episodes))
        (_, ret, _), _ = jax.lax.scan(step, carry, None, episode_length)
        return ret

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def run_chunk_seed(ts: TrainState):
        ts, m = jax.lax.scan(update_step, ts, None, sizes["updates_per_chunk"])
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        metrics = {k: m[k].mean() for k in ("critic_loss", "actor_loss", "penalty", "q_mean",
                                            "target_mean")}
        metrics.update(
            eval_return=across_devices(
                evaluate(ts.actor_params, ts.obs_stats, k_eval, env_split=eval_split).mean()),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(), sigma=m["sigma"][-1],
            lr=lr(ts.update * alg["num_epochs"] * alg["num_minibatches"]),
            finite_critic_loss=jnp.isfinite(m["critic_loss"]).all(),
            finite_actor_loss=jnp.isfinite(m["actor_loss"]).all(),
            finite_critic_params=finite(ts.critic_params),
            finite_actor_params=finite(ts.actor_params),
        )
        return ts, metrics

    # Where the [seeds, ...] arrays live. Data-parallel: replicated, except the per-env arrays
    # (running returns, env-state leaves with an env axis; not e.g. MuJoCo Warp's shared
    # buffers), split along their env axis. Seeds-parallel: every array split along its seeds.
    if split_envs:
        key = jax.random.PRNGKey(0)
        shapes = jax.eval_shape(  # one seed's
            VecEnv(env, num_envs, episode_length, randomizer=randomizer).reset, key,
            None if randomizer is None else key)
        per_env = lambda x: P(None, AXIS) if x.ndim and x.shape[0] == num_envs else P()
        env_spec = EnvState(jax.tree.map(per_env, shapes.inner), jax.tree.map(per_env, shapes.first),
                            P(None, AXIS), P(None, AXIS), P(), jax.tree.map(per_env, shapes.model_keys))
        ts_spec = TrainState(P(), P(), P(), P(), P(), P(), P(None, AXIS), env_spec, P(), P())
        seed_spec = metric_spec = P()
    else:
        ts_spec = seed_spec = metric_spec = P(AXIS)

    # check_vma=False: JAX need not track which values differ between devices (env states mix
    # per-device and constant leaves); that the replicated outputs (parameters, statistics,
    # metrics) agree follows from averaging, and tests/test_parallel.py checks it.
    shard = partial(jax.shard_map, mesh=mesh, check_vma=False)
    init_all = shard(jax.vmap(init_seed), in_specs=(seed_spec,), out_specs=ts_spec)

    def init(seed) -> TrainState:
        return init_all(seed_keys(seed, config["num_seeds"]))

    run_chunk = shard(jax.vmap(run_chunk_seed), in_specs=(ts_spec,),
                      out_specs=(ts_spec, metric_spec))

    def train(seed):
        def chunk(ts, i):
            ts, metrics = run_chunk(ts)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return ts, metrics

        # the config's precision wherever train is traced (run() also sets it globally)
        with jax.default_matmul_precision(config["matmul_precision"]):
            return jax.lax.scan(chunk, init(seed), jnp.arange(sizes["num_chunks"]))

    return Trainer(sizes, init, run_chunk, train, policy, evaluate, vec_env, env, actor)


def make_train(config: dict, env=None, episode_length=None, log_fn: Callable | None = None):
    """`train(seed) -> (final TrainState per seed, metrics [chunks, seeds])`, jit-able: every
    chunk in one jitted scan (see make_trainer)."""
    return make_trainer(config, env, episode_length, log_fn).train


# ----------------------------------------------------------------------------------------------
# Logging, checkpoints and the run directory
# ----------------------------------------------------------------------------------------------

METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "train_episodes", "critic_loss", "actor_loss", "penalty", "q_mean", "target_mean",
                 "sigma", "lr"]
FINITE_CHECKS = [("finite_critic_loss", "critic loss"), ("finite_actor_loss", "actor loss"),
                 ("finite_critic_params", "critic parameters"),
                 ("finite_actor_params", "actor parameters")]
CHECKPOINT = "checkpoint.safetensors"
# Settings that may change when a run is resumed: they do not affect what is trained.
RESUME_FREE = ("mode", "run_dir", "resume", "checkpoint_every", "checkpoint_envs", "eval", "video",
               "wandb", "env.menagerie_path", "parallel")
# The TrainState leaves that checkpoint_envs=false leaves out: where each env's episode stands.
ENV_LEAVES = (".env_state", ".disc_return")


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
            self.wandb.log({**{k: float(np.mean(metrics[k])) for k in METRIC_FIELDS[4:]},
                            "env_steps": env_steps, "wall_time": elapsed}, step=env_steps)
        total = self.sizes["num_updates"] * self.sizes["batch"]
        sps = env_steps * len(seeds) / max(elapsed, 1e-9)
        eta = (total - env_steps) * len(seeds) / max(sps, 1e-9)
        ev = metrics["eval_return"]
        self.print(
            f"[{self.config['env']['name']}] {count(env_steps)}/{count(total)} env steps "
            f"({100 * env_steps / total:.0f}%) | {sps:,.0f} steps/s | eval return "
            f"{ev.mean():.1f} ± {ev.std():.1f} over {len(seeds)} seed(s) | "
            f"elapsed {elapsed:.0f}s | ETA {eta:.0f}s"
        )
        for key, name in FINITE_CHECKS:
            bad = np.flatnonzero(~metrics[key].astype(bool))
            if bad.size:
                where = f" (seed {int(seeds[bad[0]])})" if len(seeds) > 1 else ""
                raise FloatingPointError(
                    f"Training diverged: the {name} became NaN/Inf by update {update} "
                    f"(env step {env_steps}){where}; metrics so far are in "
                    f"{self.path or 'memory'}. Try a lower alg.lr_start or alg.normalize_reward=true."
                )


def read_metrics(path: Path) -> list[dict]:
    """metrics.csv as a list of rows (numbers as float, seed/update/env_steps as int)."""
    with open(path, newline="") as f:
        return [{k: (int(float(v)) if k in ("seed", "update", "env_steps") else float(v))
                 for k, v in row.items()} for row in csv.DictReader(f)]


def read_yaml(path: Path) -> dict:
    import yaml

    return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}


def flat_arrays(tree, prefix: str) -> dict:
    from flax.traverse_util import flatten_dict

    flat = flatten_dict(jax.tree.map(np.asarray, tree), sep="/")
    return {f"{prefix}/{k}": np.array(v) for k, v in flat.items()}


def to_host(tree):
    """NumPy copies of (possibly sharded) arrays: whole arrays, also where they span hosts."""
    from jax.experimental.multihost_utils import process_allgather

    return process_allgather(tree, tiled=True)


def save_params(ts: TrainState, config: dict, run_dir: Path) -> list[Path]:
    """Actor/critic parameters and normaliser statistics, one safetensors file per seed."""
    from flax.core import unfreeze
    from safetensors.numpy import save_file

    paths = []
    for i in range(config["num_seeds"]):
        seed_i = partial(jax.tree.map, lambda x: x[i])
        tensors = {**flat_arrays(unfreeze(seed_i(ts.actor_params)), "actor"),
                   **flat_arrays(unfreeze(seed_i(ts.critic_params)), "critic"),
                   **flat_arrays(seed_i(ts.reward_stats._asdict()), "reward_norm")}
        for stream, stats in ts.obs_stats.items():
            tensors.update(flat_arrays(seed_i(stats._asdict()), f"obs_norm/{stream}"))
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path.with_suffix(".tmp")))
        os.replace(path.with_suffix(".tmp"), path)
        paths.append(path)
    return paths


def save_checkpoint(ts: TrainState, run_dir: Path, chunks_done: int, update: int,
                    wall_time: float, envs: bool = True) -> Path:
    """Everything needed to continue exactly: the whole TrainState of all seeds (parameters,
    optimiser states, normaliser statistics, running returns, env states, update counter, RNG),
    one tensor per leaf named by its path, written atomically; where the run stands goes in the
    file's metadata. envs=False leaves out the env states (for MJX almost half of the file), so
    that the file is smaller to move between machines; a run resumed from it starts new episodes."""
    from safetensors.numpy import save_file

    leaves, _ = jax.tree_util.tree_flatten_with_path(jax.device_get(ts))
    tensors = {jax.tree_util.keystr(path): np.array(x) for path, x in leaves}
    if not envs:
        tensors = {k: v for k, v in tensors.items() if not k.startswith(ENV_LEAVES)}
    meta = dict(chunks_done=chunks_done, update=update, wall_time=wall_time, envs=envs)
    tmp = run_dir / (CHECKPOINT + ".tmp")
    save_file(tensors, str(tmp), metadata={k: json.dumps(v) for k, v in meta.items()})
    os.replace(tmp, run_dir / CHECKPOINT)
    return run_dir / CHECKPOINT


def load_checkpoint(run_dir: Path, template, fresh_init: Callable | None = None
                    ) -> tuple[TrainState, dict]:
    """The TrainState saved by save_checkpoint, in the structure of `template` (e.g. the
    jax.eval_shape of init), and the checkpoint's metadata. A checkpoint saved without env
    states takes them from `fresh_init(meta)`, a newly initialised TrainState."""
    from safetensors import safe_open

    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    with safe_open(str(run_dir / CHECKPOINT), framework="numpy") as f:
        meta = {k: json.loads(v) for k, v in f.metadata().items()}
        names = set(f.keys())
        fresh = {}
        if not meta.get("envs", True):
            if fresh_init is None:
                raise ConfigError(f"The checkpoint in {run_dir} holds no env states and no fresh "
                                  f"ones were given.")
            fresh = {jax.tree_util.keystr(p): x  # on the host, placed like the loaded leaves
                     for p, x in jax.tree_util.tree_flatten_with_path(to_host(fresh_init(meta)))[0]}
        for path, spec in paths:
            name = jax.tree_util.keystr(path)
            if fresh and name.startswith(ENV_LEAVES):
                x = np.asarray(fresh[name])
            else:
                x = f.get_tensor(name) if name in names else None
            if x is None or x.shape != spec.shape or x.dtype != spec.dtype:
                raise ConfigError(
                    f"The checkpoint in {run_dir} does not fit this config and code (state "
                    f"{name} is {'missing' if x is None else f'{x.dtype}{list(x.shape)}'}, "
                    f"expected {spec.dtype}{list(spec.shape)}).")
            leaves.append(jax.device_put(x))
    return jax.tree_util.tree_unflatten(treedef, leaves), meta


def fresh_envs(trainer: Trainer, seed: int, meta: dict) -> TrainState:
    """A new TrainState for a resume without env states, its env reset keys folded with the
    chunks done, so that the envs' episodes do not repeat the first chunks' resets."""
    ts = jax.jit(trainer.init)(seed)
    rng = jax.vmap(jax.random.fold_in, (0, None))(ts.env_state.rng, meta["chunks_done"])
    return ts._replace(env_state=ts.env_state._replace(rng=rng))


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
    col = header.strip().split(",").index("update")
    kept = [line for line in lines if int(float(line.split(",")[col])) <= update]
    tmp = path.with_suffix(".tmp")
    tmp.write_text(header + "".join(kept))
    os.replace(tmp, path)
    return read_metrics(path)


def run(config: dict, run_dir: Path, env=None, episode_length=None) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, a checkpoint and the latest
    params every `checkpoint_every` chunks, summary.json and learning_curve.png to run_dir.
    With config['resume'], continue run_dir's interrupted run from its last checkpoint. A
    Python loop drives the jitted, seed-vmapped run_chunk; `env` as in make_trainer."""
    import yaml

    run_dir = Path(run_dir)
    validate(config)
    if config["parallel"]["distributed"]:  # one process per host, all running this same command
        par = config["parallel"]
        jax.distributed.initialize(par.get("coordinator_address"), par.get("num_processes"),
                                   par.get("process_id"))
        print(f"Process {jax.process_index()} of {jax.process_count()}: "
              f"{jax.local_device_count()} local of {jax.device_count()} devices.")
        if jax.process_index() != 0:  # only the first process writes the run directory
            run_dir = run_dir / f"process{jax.process_index()}"
    resume = bool(config.get("resume"))
    if resume:
        prepare_resume(config, run_dir)
    elif (run_dir / CHECKPOINT).exists():
        raise ConfigError(f"{run_dir} already holds a run's checkpoint; pass resume=true to "
                          f"continue it, or choose another run_dir.")
    run_dir.mkdir(parents=True, exist_ok=True)
    if jax.default_backend() == "cpu":
        print("No GPU found: JAX runs on the CPU, where MJX steps only a few hundred envs/s; "
              "expect full-size runs to take days (running anyway).")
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
                               name=f"pqn_{config['env']['name']}_s{config['seed']}",
                               id=id_file.read_text().strip(), resume="allow")
    trainer = make_trainer(config, env, episode_length)
    sizes = trainer.sizes
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    ts, rows, start, elapsed = None, None, 0, 0.0
    if resume:
        ts, meta = load_checkpoint(run_dir, jax.eval_shape(trainer.init, config["seed"]),
                                   lambda meta: fresh_envs(trainer, config["seed"], meta))
        rows = truncate_metrics(run_dir / "metrics.csv", meta["update"])
        start, elapsed = meta["chunks_done"], meta["wall_time"]
        print(f"Resuming {run_dir} after chunk {start}/{sizes['num_chunks']} (update "
              f"{meta['update']}, {count(meta['update'] * sizes['batch'])} env steps)"
              + ("." if meta.get("envs", True) else "; the checkpoint holds no env states "
                 "(checkpoint_envs=false), so every env starts a new episode."))
    logger = RunLogger(config, sizes, run_dir, wandb_run, rows=rows)
    print(f"Compiling ({sizes['num_updates']} updates of {sizes['batch']} env steps, "
          f"{config['num_seeds']} seed(s), {sizes['num_chunks']} evaluations)...")
    t = time.time()
    if ts is None:
        ts = jax.jit(trainer.init)(config["seed"])
    run_chunk = jax.jit(trainer.run_chunk, donate_argnums=0).lower(ts).compile()
    print(f"Compiled in {time.time() - t:.0f}s; training.")
    logger.start(elapsed)
    every = config.get("checkpoint_every", 1)
    try:
        for chunk in range(start, sizes["num_chunks"]):
            ts, metrics = run_chunk(ts)
            logger(chunk, to_host(metrics))
            done = chunk + 1
            if done % every == 0 or done == sizes["num_chunks"]:
                state = to_host(ts)
                save_checkpoint(state, run_dir, done, done * sizes["updates_per_chunk"],
                                time.time() - logger.t0, config.get("checkpoint_envs", True))
                save_params(state, config, run_dir)
    except FloatingPointError as e:  # divergence, after the metrics so far are written
        raise SystemExit(str(e)) from None
    wall = time.time() - logger.t0
    last = [r for r in logger.rows if r["update"] == sizes["num_updates"]]
    finals = np.array([r["eval_return"] for r in last])
    env_steps = sizes["num_updates"] * sizes["batch"]
    summary = dict(algorithm="pqn_playground", env=config["env"]["name"],
                   seeds=[r["seed"] for r in last],
                   final_eval_return=finals.tolist(), final_eval_mean=float(finals.mean()),
                   final_eval_std=float(finals.std()), env_steps=env_steps,
                   train_seconds=wall, compile_seconds=logger.t0 + elapsed - t,
                   steps_per_second=env_steps * config["num_seeds"] / wall,
                   resumed_at_chunk=start if resume else None,
                   device=str(jax.devices()[0].device_kind), backend=jax.default_backend(),
                   num_devices=len(select_devices(config)),
                   parallel_mode=config["parallel"]["mode"])
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_run(run_dir)
    print(f"Final eval return {summary['final_eval_mean']:.1f} ± {summary['final_eval_std']:.1f} "
          f"({len(finals)} seed(s)) after {wall:.0f}s; outputs in {run_dir}")
    if wandb_run is not None:
        wandb_run.summary.update(summary)
        wandb_run.finish()
    return summary


# ----------------------------------------------------------------------------------------------
# Using a run directory: evaluation, video, ONNX export, learning curve
# ----------------------------------------------------------------------------------------------


def load_run(run_dir: Path, env=None, episode_length=None):
    """A run directory's config, a Trainer for it (only its nominal envs are used) and the
    latest parameters per seed: [(seed, actor_params, obs_stats)]."""
    from flax.traverse_util import unflatten_dict
    from safetensors.numpy import load_file

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").exists():
        raise ConfigError(f"{run_dir} is not a run directory of this script (no config.yaml); "
                          f"pass run_dir=<a directory that pqn_playground.py trained in>.")
    config = read_yaml(run_dir / "config.yaml")
    files = sorted(run_dir.glob("params_seed*.safetensors"),
                   key=lambda p: int(p.stem.removeprefix("params_seed")))
    if not files:
        raise ConfigError(f"{run_dir} holds no params_seed<N>.safetensors yet (they are written "
                          f"with every checkpoint).")
    params = []
    for path in files:
        tree = unflatten_dict({tuple(k.split("/")): jnp.asarray(v)
                               for k, v in load_file(str(path)).items()})
        stats = {k: RunningStats(**v) for k, v in tree["obs_norm"].items()}
        params.append((int(path.stem.removeprefix("params_seed")), tree["actor"], stats))
    config["env"]["randomize"] = False  # no randomised training envs are needed here
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    return config, make_trainer(config, env, episode_length), params


def evaluate_run(run_dir: Path, episodes: int, env=None, episode_length=None) -> dict:
    """Mean ± std of the undiscounted return over `episodes` episodes of the deterministic
    policy, per seed of the run (the nominal task, eval RNG = the seed); writes eval.json."""
    if not (isinstance(episodes, int) and episodes > 0):
        raise ConfigError(f"eval.episodes must be a positive integer, got {episodes!r}.")
    config, trainer, params = load_run(run_dir, env, episode_length)
    evaluate = jax.jit(trainer.evaluate, static_argnums=3)
    per_seed = []
    for seed, actor_params, stats in params:
        returns = np.asarray(evaluate(actor_params, stats, jax.random.PRNGKey(seed), episodes))
        per_seed.append(dict(seed=seed, mean=float(returns.mean()), std=float(returns.std()),
                             returns=returns.tolist()))
        print(f"[{config['env']['name']}] seed {seed}: eval return {returns.mean():.1f} ± "
              f"{returns.std():.1f} over {episodes} episodes")
    means = np.array([r["mean"] for r in per_seed])
    result = dict(env=config["env"]["name"], episodes=episodes, mean=float(means.mean()),
                  std_over_seeds=float(means.std()), seeds=per_seed)
    (Path(run_dir) / "eval.json").write_text(json.dumps(result, indent=2))
    print(f"Mean over {len(per_seed)} seed(s): {result['mean']:.1f} ± "
          f"{result['std_over_seeds']:.1f}; written to {Path(run_dir) / 'eval.json'}")
    return result


def use_ffmpeg():
    """mediapy writes MP4 through an ffmpeg binary: the system's, else imageio-ffmpeg's."""
    import shutil

    import mediapy

    if shutil.which("ffmpeg") is None:
        try:
            import imageio_ffmpeg
        except ImportError:
            raise ConfigError("Writing an MP4 needs ffmpeg; pip install 'purejaxql[video]' "
                              "(imageio-ffmpeg) or install the system's ffmpeg.") from None
        mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
    return mediapy


def record_video(run_dir: Path, seed=None, frames=None, width=640, height=480, camera=None,
                 env=None, episode_length=None) -> Path:
    """Render one episode of the deterministic policy of one seed (default: the run's first)
    with Playground's renderer to video_seed<N>.mp4; `frames` cuts it short. Needs an OpenGL
    backend: MUJOCO_GL=egl (set by the command line unless given) or MUJOCO_GL=osmesa."""
    mediapy = use_ffmpeg()
    config, trainer, params = load_run(run_dir, env, episode_length)
    chosen = [p for p in params if seed is None or p[0] == seed]
    if not chosen:
        raise ConfigError(f"video.seed={seed} is not a seed of {run_dir} (it has "
                          f"{', '.join(str(p[0]) for p in params)}).")
    seed, actor_params, stats = chosen[0]
    venv = trainer.vec_env(1)
    frames = int(frames or venv.episode_length)

    def step(state, _):  # the env's own step, without VecEnv's auto-reset: the last frame stays
        inner = venv._step(state, trainer.policy(actor_params, stats, venv.obs(state)))
        return state._replace(inner=inner), (inner, inner.done.astype(bool))

    start = jax.jit(venv.reset)(jax.random.PRNGKey(seed))
    _, (inner, done) = jax.jit(lambda s: jax.lax.scan(step, s, None, frames - 1))(start)
    done = np.asarray(done[:, 0])
    steps = int(np.argmax(done)) + 1 if done.any() else frames - 1  # up to the terminal frame

    def one(x):  # drop the env axis where there is one (not on MuJoCo Warp's shared buffers)
        return x[0] if x.ndim and x.shape[0] == 1 else x

    trajectory = [jax.tree.map(one, start.inner)]
    trajectory += [jax.tree.map(lambda x: one(x[t]), inner) for t in range(steps)]
    try:
        images = trainer.env.render(trajectory, height=height, width=width, camera=camera)
    except Exception as e:
        raise ConfigError(
            f"Rendering failed ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
            f"it needs an OpenGL backend: MUJOCO_GL=egl (an NVIDIA driver, or Mesa's libegl1 and "
            f"libgl1-mesa-dri) or MUJOCO_GL=osmesa (libosmesa6).") from None
    path = Path(run_dir) / f"video_seed{seed}.mp4"
    mediapy.write_video(str(path), images, fps=round(1.0 / float(trainer.env.dt)))
    print(f"Wrote {len(images)} frames to {path}")
    return path


def export_onnx(run_dir: Path, env=None, episode_length=None) -> list[Path]:
    """actor_seed<N>.onnx per seed: raw observation [batch, obs] -> deterministic action
    [batch, act], the observation normalisation folded in (through jax2onnx)."""
    try:
        from jax2onnx import to_onnx
    except ImportError:
        raise ConfigError("ONNX export needs jax2onnx (and onnxruntime to run the model); "
                          "pip install 'purejaxql[export]'.") from None
    config, trainer, params = load_run(run_dir, env, episode_length)
    paths = []
    for seed, actor_params, stats in params:
        def act(obs):
            return trainer.policy(actor_params, stats, {"actor": obs})

        model = to_onnx(act, [("batch", *stats["actor"].mean.shape)], input_names=["obs"],
                        output_names=["action"], model_name=f"pqn_actor_{config['env']['name']}")
        path = Path(run_dir) / f"actor_seed{seed}.onnx"
        path.write_bytes(model.SerializeToString())
        paths.append(path)
        print(f"Wrote {path}")
    return paths


def plot_run(run_dir: Path) -> Path:
    """learning_curve.png: eval return vs env steps and vs wall-clock, each seed and the mean."""
    from matplotlib.figure import Figure

    run_dir = Path(run_dir)
    if not (run_dir / "metrics.csv").exists():
        raise ConfigError(f"{run_dir} holds no metrics.csv to plot.")
    rows = read_metrics(run_dir / "metrics.csv")
    if not rows:
        raise ConfigError(f"{run_dir / 'metrics.csv'} has no rows yet.")
    seeds = sorted({r["seed"] for r in rows})
    updates = sorted({r["update"] for r in rows})
    table = {(r["seed"], r["update"]): r for r in rows}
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
        ax.set(xlabel=label, ylabel="eval return")
        ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    task = (read_yaml(run_dir / "config.yaml").get("env") or {}).get("name", run_dir.name)
    fig.suptitle(f"{task}: deterministic policy, {len(seeds)} seed(s)")
    path = run_dir / "learning_curve.png"
    fig.savefig(path, dpi=110)
    return path


def config_from_hydra(cfg) -> dict:
    from omegaconf import OmegaConf

    config = OmegaConf.to_container(cfg, resolve=True)
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


MODES = ("train", "eval", "video", "export", "plot")

if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="pqn_playground")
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
                check_env_name(config["env"]["name"], playground_domains())
                run(config, run_dir)
            elif mode == "eval":
                evaluate_run(run_dir, config["eval"]["episodes"])
            elif mode == "video":
                os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is first imported
                record_video(run_dir, **config["video"])
            elif mode == "export":
                export_onnx(run_dir)
            elif mode == "plot":
                print(f"Wrote {plot_run(run_dir)}")
            else:
                raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}.")
        except ConfigError as e:
            raise SystemExit(str(e)) from None

    sys.argv[1:] = expand_resume(sys.argv[1:])
    main()
