"""PQN for the MinAtar games of gymnax (discrete actions, 10x10xC binary images).

PQN (Gallici et al., 2025) is online Q-learning with Q(lambda) targets over short rollouts from
many parallel environments, LayerNorm in the network, several epochs of minibatch updates per
rollout, and no replay buffer or target network:

  explore   epsilon-greedy in Q(s, .), epsilon decays linearly from eps_start to eps_end
  target    G_t = r_t + gamma * (1 - term_t) * [(1 - lam_t) * max_a Q(s'_t, a) + lam_t * G_{t+1}]
            computed once per rollout with the current network (s'_t the true next state;
            lam_t = 0 where the episode ended and at the last step of the rollout)
  loss      0.5 * (Q(s_t, a_t) - G_t)^2, several epochs of shuffled minibatches per rollout.

The file reads top to bottom: games and validation, the Q-network, the environment wrapper
(auto-reset that keeps the true final observation, own time limit), Q(lambda) targets, losses
and schedules, `make_trainer` (`init`, and `run_chunk`: one evaluation chunk, vmapped over seeds,
as a lax.scan over updates -- rollout scan, target scan, epochs x minibatches scans -- then a
greedy evaluation on separate envs; `train` runs every chunk in one jitted lax.scan), logging and
checkpoints, `run` (a Python loop over chunks that checkpoints between them and can resume), the
modes that use a run directory (eval, learning curve) and `main`.

Several devices (`parallel.mode`): `data` splits every seed's envs over the devices with
shard_map, each device rolls out and computes targets for its envs, and gradients (and the
logged statistics) are averaged across devices, so all devices hold identical parameters and
the result equals a one-device run of the same global batch; `seeds` places the vmapped seeds
on different devices instead. One device runs the same code on a one-device mesh.

    python purejaxql/pqn_minatar.py env=Breakout-MinAtar
    python purejaxql/pqn_minatar.py env=Asterix-MinAtar num_seeds=10 alg.lr=1e-3
    python purejaxql/pqn_minatar.py -m env=Breakout-MinAtar,Freeway-MinAtar seed=0,1,2
    python purejaxql/pqn_minatar.py parallel.mode=seeds num_seeds=8   # seeds over all GPUs
    python purejaxql/pqn_minatar.py resume=runs/x                     # continue a crashed run
    python purejaxql/pqn_minatar.py mode=eval|plot run_dir=runs/x
"""

import csv
import json
import os
import sys
import time
import uuid
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, PartitionSpec as P

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
GAMES = ("Breakout-MinAtar", "Asterix-MinAtar", "Freeway-MinAtar", "SpaceInvaders-MinAtar")
AXIS = "devices"  # the mesh axis the envs (parallel.mode=data) or the seeds (=seeds) are split over


class ConfigError(ValueError):
    """A bad setting, reported in one sentence before anything is compiled."""


# ----------------------------------------------------------------------------------------------
# Games and validation
# ----------------------------------------------------------------------------------------------


def check_env_name(name) -> None:
    if name not in GAMES:
        raise ConfigError(f"Unknown env '{name}'; valid names are: {', '.join(sorted(GAMES))}.")


def validate(config: dict) -> None:
    """Fail fast, in one sentence per problem, on settings that cannot train."""
    alg = config["alg"]
    check_env_name(config.get("env"))
    for key in ("num_envs", "num_steps", "num_epochs", "num_minibatches", "num_eval_envs",
                "conv_filters", "conv_kernel", "hidden", "total_timesteps"):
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
    if alg["truncation"] not in ("bootstrap", "terminal"):
        raise ConfigError(
            f"alg.truncation must be 'bootstrap' or 'terminal', got {alg['truncation']!r}."
        )
    if not 0.0 < alg["eps_decay_fraction"] <= 1.0:
        raise ConfigError("alg.eps_decay_fraction must lie in (0, 1].")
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
    Random draws are made for the global batch and then sliced, so an env's actions and resets do
    not depend on how the envs are split over devices."""

    size: int  # envs on this device
    count: int = 1  # devices the envs are split over

    @property
    def total(self) -> int:
        return self.size * self.count

    def local(self, x):
        if self.count == 1:
            return x
        return jax.lax.dynamic_slice_in_dim(x, jax.lax.axis_index(AXIS) * self.size, self.size)

    def device_key(self, rng):  # a different key on each device holding part of the envs
        return rng if self.count == 1 else jax.random.fold_in(rng, jax.lax.axis_index(AXIS))


def make_game(name: str):
    """gymnax env and its default params (params.max_steps_in_episode is the time limit)."""
    import gymnax

    check_env_name(name)
    return gymnax.make(name)


# ----------------------------------------------------------------------------------------------
# Q-network: conv -> LayerNorm -> ReLU -> dense -> LayerNorm -> ReLU -> Q-values
# ----------------------------------------------------------------------------------------------


class QNetwork(nn.Module):
    """The authors' MinAtar network: one 'VALID' 3x3 conv and one hidden dense layer, LayerNorm
    and ReLU after each, He-normal init, a linear head with one output per action. The 0/1
    observation planes go in as they are (the authors' script divides them by 255, an Atari
    leftover that LayerNorm after the conv largely undoes)."""

    num_actions: int
    filters: int = 16
    kernel: int = 3
    hidden: int = 128

    @nn.compact
    def __call__(self, obs):
        init = nn.initializers.he_normal()
        x = nn.Conv(self.filters, (self.kernel, self.kernel), padding="VALID", kernel_init=init)(obs)
        x = nn.relu(nn.LayerNorm()(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        x = nn.relu(nn.LayerNorm()(nn.Dense(self.hidden, kernel_init=init)(x)))
        return nn.Dense(self.num_actions)(x)


# ----------------------------------------------------------------------------------------------
# Vectorised environment with auto-reset that keeps the true final observation
# ----------------------------------------------------------------------------------------------
# gymnax's own `env.step` auto-resets and hides s_{t+1} of a finished episode in its info dict.
# This wrapper calls the raw `reset_env`/`step_env`, counts episode steps itself (the time limit
# is params.max_steps_in_episode) and returns both the observation to act on next and the true
# s_{t+1}, with terminations (no bootstrap) and time-limit truncations told apart.


class EnvState(NamedTuple):
    inner: Any  # the games' own (batched) state
    obs: jax.Array  # observation to act on
    steps: jax.Array  # steps taken in the current episode
    ep_return: jax.Array  # undiscounted return of the current episode


class Step(NamedTuple):
    obs: jax.Array  # observation to act on next (reset observation where the episode ended)
    next_obs: jax.Array  # true s_{t+1}, also where the episode ended
    reward: jax.Array
    terminated: jax.Array  # the episode ended in a terminal state (no bootstrap)
    truncated: jax.Array  # the episode hit its time limit (bootstrap from next_obs)
    episode_return: jax.Array  # return of the episode that just ended (0 elsewhere)


class VecEnv:
    """Batched reset/step over `num_envs` copies of a gymnax env, observations as float32.
    With `split` (data-parallel), this device's part of `split.total` envs."""

    def __init__(self, env, params, num_envs: int, split: EnvSplit | None = None):
        self.env, self.params = env, params
        self.split = split or EnvSplit(num_envs)
        self.num_envs = self.split.size
        self.max_steps = int(params.max_steps_in_episode)
        self._reset = jax.vmap(env.reset_env, in_axes=(0, None))
        self._step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))

    def keys(self, rng):  # one key per env of the global batch, this device's slice
        return self.split.local(jax.random.split(rng, self.split.total))

    def reset(self, rng) -> EnvState:
        obs, inner = self._reset(self.keys(rng), self.params)
        zeros = jnp.zeros(self.num_envs)
        return EnvState(inner, obs.astype(jnp.float32), zeros.astype(jnp.int32), zeros)

    def step(self, state: EnvState, action, rng) -> tuple[EnvState, Step]:
        k_step, k_reset = jax.random.split(rng)
        out = self._step(self.keys(k_step), state.inner, action, self.params)
        # gymnax 1.0.1's MinAtar step_env returns (obs, state, reward, terminated, info), where
        # `terminated` is the game's own end and excludes the time limit; some gymnax versions
        # return (obs, state, reward, terminated, truncated, info) instead.
        if len(out) == 6:
            next_obs, inner, reward, terminated, env_truncated, _ = out
        else:
            (next_obs, inner, reward, terminated, _), env_truncated = out, False
        next_obs, terminated = next_obs.astype(jnp.float32), terminated.astype(bool)
        steps = state.steps + 1
        truncated = ((steps >= self.max_steps) | env_truncated) & ~terminated
        done = terminated | truncated
        ep_return = state.ep_return + reward
        reset_obs, reset_inner = self._reset(self.keys(k_reset), self.params)

        def where_done(a, b):
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        obs = where_done(reset_obs.astype(jnp.float32), next_obs)
        inner = jax.tree.map(where_done, reset_inner, inner)
        new_state = EnvState(inner, obs, jnp.where(done, 0, steps), jnp.where(done, 0.0, ep_return))
        return new_state, Step(obs, next_obs, reward, terminated, truncated,
                               jnp.where(done, ep_return, 0.0))


# ----------------------------------------------------------------------------------------------
# Q(lambda) targets
# ----------------------------------------------------------------------------------------------


def q_lambda_targets(rewards, next_values, terminated, done, gamma, lam):
    """Peng's Q(lambda) returns over a rollout, all arrays [T, N]:

        G_t = r_t + gamma * (1 - term_t) * [(1 - lam_t) * V(s'_t) + lam_t * G_{t+1}]

    V(s'_t) = max_a Q(s'_t, a) of the true next state s'_t. The trace is cut (lam_t = 0) where
    the episode ended (s_{t+1} belongs to a new episode) and at the last step (no G_T), so target
    T-1 bootstraps from V(s'_{T-1}) and target T-2 mixes V(s'_{T-2}) with G_{T-1}.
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


def rollout_targets(q_fn, traj, gamma, lam, truncation="bootstrap"):
    """Targets [T, N] of a rollout `traj` (a Transition, below, with [T, N] leading axes):
    V(s'_t) = max_a q_fn(s'_t)[a] on the true next observations; truncation='terminal' treats a
    time-limit end like a termination (no bootstrap)."""
    done = traj.terminated | traj.truncated
    next_values = q_fn(traj.next_obs).max(-1)
    terminal = done if truncation == "terminal" else traj.terminated
    return q_lambda_targets(traj.reward, next_values, terminal, done, gamma, lam)


# ----------------------------------------------------------------------------------------------
# Losses and schedules
# ----------------------------------------------------------------------------------------------


def td_loss(q_values, actions, targets):
    """0.5 * mean (Q(s, a) - G)^2 over the batch; q_values [B, A], actions and targets [B]."""
    q = jnp.take_along_axis(q_values, actions[:, None], axis=-1)[:, 0]
    return 0.5 * jnp.mean((q - targets) ** 2), q


def epsilon(progress, start, end, decay_fraction):
    """Exploration epsilon, linear from start to end over the first decay_fraction of training."""
    return start + (end - start) * jnp.clip(progress / decay_fraction, 0.0, 1.0)


def eps_greedy(rng, q_values, eps, split: EnvSplit | None = None):
    """Per row of q_values [N, A]: a uniformly random action with probability eps, else argmax.
    With `split`, q_values are this device's rows of the global batch (see EnvSplit)."""
    k_explore, k_action = jax.random.split(rng)
    n, num_actions = q_values.shape
    split = split or EnvSplit(n)
    random_action = split.local(jax.random.randint(k_action, (split.total,), 0, num_actions))
    explore = split.local(jax.random.uniform(k_explore, (split.total,))) < eps
    return jnp.where(explore, random_action, jnp.argmax(q_values, axis=-1))


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


class TrainState(NamedTuple):
    params: Any
    opt_state: Any
    env_state: EnvState
    update: jax.Array
    rng: jax.Array


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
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
    evaluate: Callable  # evaluate(params, rng, n) -> n greedy episode returns (one seed)
    network: nn.Module


def seed_keys(seed, num_seeds: int):
    """One PRNG key per vmapped seed. Seed i of a `num_seeds` run is labelled `seed + i` in the
    metrics and trains from PRNGKey(seed + i), exactly as the single run `seed=seed+i` does."""
    if jnp.ndim(seed) != 0 or not jnp.issubdtype(jnp.result_type(seed), jnp.integer):
        # a PRNG key (as purejaxrl's train takes) would broadcast into extra seeds unnoticed
        raise TypeError(f"train(seed) takes one integer seed, e.g. train(0), but got a "
                        f"{jnp.result_type(seed)}{list(jnp.shape(seed))} value (the PRNG keys are "
                        f"made inside, one per seed).")
    return jax.vmap(jax.random.PRNGKey)(seed + jnp.arange(num_seeds))


def make_trainer(config: dict, env=None, log_fn: Callable | None = None) -> Trainer:
    """Build the jit-able pieces of training (see Trainer). `run` drives `init` and `run_chunk`
    from a Python loop over chunks (checkpointing between them); `train` runs every chunk inside
    one `lax.scan`, calling `log_fn(chunk, metrics)` on the host after each, for tests and
    benchmarks. Both give the same chunks from the same state.

    `env`, a (gymnax env, env params) pair, replaces the game named by config['env'] (for tests).
    """
    validate(config)
    alg = config["alg"]
    game, game_params = make_game(config["env"]) if env is None else env
    sizes = schedule_sizes(config)
    num_envs, num_steps = alg["num_envs"], alg["num_steps"]

    # Devices: a 1-D mesh. parallel.mode=data splits each seed's envs over it (EnvSplit) and
    # averages gradients over the devices; parallel.mode=seeds splits the seeds instead.
    devices = select_devices(config)
    mesh = Mesh(np.array(devices), (AXIS,))
    split_envs = config["parallel"]["mode"] == "data"
    n_split = len(devices) if split_envs else 1
    split = EnvSplit(num_envs // n_split, n_split)
    train_env = VecEnv(game, game_params, num_envs, split)
    eval_split = EnvSplit(alg["num_eval_envs"] // n_split, n_split)
    local_batch = sizes["batch"] // n_split

    def across_devices(x, op=jax.lax.pmean):  # data-parallel: combine the devices' envs
        return op(x, AXIS) if split_envs else x
    num_actions = game.action_space(game_params).n
    obs_shape = game.observation_space(game_params).shape

    network = QNetwork(num_actions, alg["conv_filters"], alg["conv_kernel"], alg["hidden"])
    grad_steps = sizes["num_updates"] * alg["num_epochs"] * alg["num_minibatches"]
    lr = optax.linear_schedule(alg["lr"], alg["lr_end"], grad_steps)
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.radam(lr))
    gamma, lam = alg["gamma"], alg["lam"]

    def init(rng) -> TrainState:
        rng, k_net, k_env = jax.random.split(rng, 3)
        params = network.init(k_net, jnp.zeros(obs_shape))
        ts = TrainState(params, tx.init(params), train_env.reset(k_env), jnp.asarray(0), rng)
        # no weakly typed leaves (gymnax's states have some): a state restored from a checkpoint
        # then has exactly init's types, and run_chunk compiles (and caches) once for both
        return jax.tree.map(lambda x: jax.lax.convert_element_type(x, x.dtype), ts)

    def update_step(ts: TrainState, _):
        eps = epsilon(ts.update / sizes["num_updates"], alg["eps_start"], alg["eps_end"],
                      alg["eps_decay_fraction"])

        # 1. Rollout: num_steps steps in num_envs envs with the epsilon-greedy policy.
        def env_step(env_state, rng):
            k_act, k_env = jax.random.split(rng)
            action = eps_greedy(k_act, network.apply(ts.params, env_state.obs), eps, split)
            next_state, out = train_env.step(env_state, action, k_env)
            return next_state, Transition(env_state.obs, action, out.reward, out.next_obs,
                                          out.terminated, out.truncated, out.episode_return)

        rng, k_roll, k_perm = jax.random.split(ts.rng, 3)
        env_state, traj = jax.lax.scan(env_step, ts.env_state, jax.random.split(k_roll, num_steps))

        # 2. Q(lambda) targets with the current network, computed once per rollout.
        targets = rollout_targets(partial(network.apply, ts.params), traj, gamma, lam,
                                  alg["truncation"])
        done = traj.terminated | traj.truncated

        # 3. Several epochs of shuffled minibatch updates. Data-parallel: each device shuffles
        # its own envs' steps, and the mean of the devices' minibatch gradients (equal-sized
        # minibatches) is the gradient of the global minibatch.
        def loss_fn(params, mb):
            loss, q = td_loss(network.apply(params, mb["obs"]), mb["action"], mb["target"])
            return loss, q.mean()

        def minibatch_step(carry, mb):
            params, opt_state = carry
            (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
            (loss, q_mean), grads = across_devices(((loss, q_mean), grads))
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), (loss, q_mean)

        batch = {"obs": traj.obs, "action": traj.action, "target": targets}
        batch = jax.tree.map(lambda x: x.reshape((local_batch,) + x.shape[2:]), batch)

        def epoch(carry, rng):
            perm = jax.random.permutation(split.device_key(rng), local_batch)
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((alg["num_minibatches"], -1) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, mbs)

        (params, opt_state), (loss, q_mean) = jax.lax.scan(
            epoch, (ts.params, ts.opt_state), jax.random.split(k_perm, alg["num_epochs"]))

        metrics = dict(td_loss=loss.mean(), q_mean=q_mean.mean(),
                       target_mean=across_devices(targets.mean()), epsilon=eps,
                       episodes=across_devices(done.sum(), jax.lax.psum),
                       return_sum=across_devices(traj.episode_return.sum(), jax.lax.psum))
        return TrainState(params, opt_state, env_state, ts.update + 1, rng), metrics

    def evaluate(params, rng, num_episodes=alg["num_eval_envs"], env_split=None):
        """Undiscounted return of one greedy episode (at most the time limit) in each of
        `num_episodes` envs (this device's part of them with `env_split`)."""
        eval_env = VecEnv(game, game_params, num_episodes, env_split)

        def cond(carry):
            _, _, alive, t, _ = carry
            return alive.any() & (t < eval_env.max_steps)

        def body(carry):
            env_state, ret, alive, t, rng = carry
            rng, key = jax.random.split(rng)
            action = jnp.argmax(network.apply(params, env_state.obs), axis=-1)
            env_state, out = eval_env.step(env_state, action, key)
            ret = ret + alive * out.reward
            alive = alive & ~(out.terminated | out.truncated)
            return env_state, ret, alive, t + 1, rng

        rng, k_reset = jax.random.split(rng)
        n = eval_env.num_envs
        carry = (eval_env.reset(k_reset), jnp.zeros(n), jnp.ones(n, bool), jnp.asarray(0), rng)
        _, ret, _, _, _ = jax.lax.while_loop(cond, body, carry)
        return ret

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def run_chunk_seed(ts: TrainState):
        ts, m = jax.lax.scan(update_step, ts, None, sizes["updates_per_chunk"])
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        metrics = {k: m[k].mean() for k in ("td_loss", "q_mean", "target_mean")}
        metrics.update(
            eval_return=across_devices(evaluate(ts.params, k_eval, env_split=eval_split).mean()),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(), epsilon=m["epsilon"][-1],
            lr=lr(ts.update * alg["num_epochs"] * alg["num_minibatches"]),
            finite_loss=jnp.isfinite(m["td_loss"]).all(),
            finite_params=finite(ts.params),
        )
        return ts, metrics

    # Where the [seeds, ...] arrays live: data-parallel, everything is replicated but the env
    # states (every leaf has an env axis), split along their env axis; seeds-parallel, every
    # array is split along its seeds.
    if split_envs:
        state_spec = TrainState(P(), P(), P(None, AXIS), P(), P())
        seed_spec = metric_spec = P()
    else:
        state_spec = seed_spec = metric_spec = P(AXIS)
    # check_vma=False: JAX need not track which values differ between devices (env states mix
    # per-device and constant leaves); that the replicated outputs (parameters, metrics) agree
    # follows from averaging gradients and statistics, and tests/test_parallel.py checks it.
    shard = partial(jax.shard_map, mesh=mesh, check_vma=False)
    init_all = shard(jax.vmap(init), in_specs=(seed_spec,), out_specs=state_spec)

    def init_seeds(seed) -> TrainState:
        return init_all(seed_keys(seed, config["num_seeds"]))

    run_chunk = shard(jax.vmap(run_chunk_seed), in_specs=(state_spec,),
                      out_specs=(state_spec, metric_spec))

    def train(seed):
        def chunk(ts, i):
            ts, metrics = run_chunk(ts)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return ts, metrics

        # the config's precision wherever train is traced (run() also sets it globally)
        with jax.default_matmul_precision(config["matmul_precision"]):
            return jax.lax.scan(chunk, init_seeds(seed), jnp.arange(sizes["num_chunks"]))

    return Trainer(sizes, init_seeds, run_chunk, train, evaluate, network)


def make_train(config: dict, log_fn: Callable | None = None, env=None):
    """Return `train(seed) -> (final TrainState per seed, metrics [chunks, seeds])`, jit-able:
    every chunk in one jitted scan (see make_trainer). `env`, a (gymnax env, env params) pair,
    replaces the game named by config['env'] (for tests); `log_fn(chunk, metrics)` is called on
    the host after every chunk."""
    return make_trainer(config, env, log_fn).train


# ----------------------------------------------------------------------------------------------
# Logging, checkpoints and the run directory
# ----------------------------------------------------------------------------------------------

ALGORITHM = "pqn_minatar"  # the name under which purejaxql.compare groups these runs
METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "train_episodes", "td_loss", "q_mean", "target_mean", "epsilon", "lr"]
FINITE_CHECKS = [("finite_loss", "TD loss"), ("finite_params", "Q-network parameters")]
CHECKPOINT = "checkpoint.safetensors"
# Settings that may change when a run is resumed: they do not affect what is trained.
RESUME_FREE = ("mode", "run_dir", "resume", "checkpoint_every", "eval", "wandb", "parallel")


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
            f"[{self.config['env']}] {count(env_steps)}/{count(total)} env steps "
            f"({100 * env_steps / total:.0f}%) | {sps:,.0f} steps/s | eval return "
            f"{ev.mean():.2f} ± {ev.std():.2f} over {len(seeds)} seed(s) | "
            f"elapsed {elapsed:.0f}s | ETA {eta:.0f}s"
        )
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


def to_host(tree):
    """NumPy copies of (possibly sharded) arrays: whole arrays, also where they span hosts."""
    from jax.experimental.multihost_utils import process_allgather

    return process_allgather(tree, tiled=True)


def save_params(ts: TrainState, config: dict, run_dir: Path) -> list[Path]:
    """Q-network parameters, one safetensors file per seed (keys like q/Conv_0/kernel), each
    written to a temporary file and renamed."""
    from flax.core import unfreeze
    from flax.traverse_util import flatten_dict
    from safetensors.numpy import save_file

    all_params = to_host(ts.params)  # numpy, also across hosts
    paths = []
    for i in range(config["num_seeds"]):
        params = unfreeze(jax.tree.map(lambda x: np.asarray(x[i]), all_params))["params"]
        tensors = {f"q/{k}": np.ascontiguousarray(v)
                   for k, v in flatten_dict(params, sep="/").items()}
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path.with_suffix(".tmp")))
        os.replace(path.with_suffix(".tmp"), path)
        paths.append(path)
    return paths


def save_checkpoint(ts: TrainState, run_dir: Path, chunks_done: int, update: int,
                    wall_time: float) -> Path:
    """Everything needed to continue exactly: the whole TrainState of all seeds (parameters,
    optimiser states, the training envs' gymnax states and last observations, episode step
    counters and returns, update counter, RNG), one tensor per leaf named by its path, written
    atomically; where the run stands goes in the file's metadata."""
    from safetensors.numpy import save_file

    leaves, _ = jax.tree_util.tree_flatten_with_path(jax.device_get(ts))
    tensors = {jax.tree_util.keystr(path): np.array(x) for path, x in leaves}
    meta = dict(chunks_done=chunks_done, update=update, wall_time=wall_time)
    tmp = run_dir / (CHECKPOINT + ".tmp")
    save_file(tensors, str(tmp), metadata={k: json.dumps(v) for k, v in meta.items()})
    os.replace(tmp, run_dir / CHECKPOINT)
    return run_dir / CHECKPOINT


def load_checkpoint(run_dir: Path, template) -> tuple[TrainState, dict]:
    """The TrainState saved by save_checkpoint, in the structure of `template` (a TrainState of
    this config, e.g. init's or its jax.eval_shape), as NumPy arrays, and the checkpoint's
    metadata."""
    from safetensors import safe_open

    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    with safe_open(str(Path(run_dir) / CHECKPOINT), framework="numpy") as f:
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
            leaves.append(x)
    return jax.tree_util.tree_unflatten(treedef, leaves), meta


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


def run(config: dict, run_dir: Path, env=None) -> dict:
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
        print("No GPU found: JAX runs on the CPU, where a full-size MinAtar run takes hours "
              "(running anyway).")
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
    trainer = make_trainer(config, env)
    sizes = trainer.sizes
    # a run from before the key existed (2026-12-20), resumed, goes on at JAX's default
    jax.config.update("jax_default_matmul_precision", config.get("matmul_precision", "default"))
    t = time.time()
    ts, rows, start, elapsed = jax.jit(trainer.init)(config["seed"]), None, 0, 0.0
    if resume:  # the checkpoint's arrays, placed (sharded) exactly as a fresh state's
        saved, meta = load_checkpoint(run_dir, ts)
        ts = jax.device_put(saved, jax.tree.map(lambda x: x.sharding, ts))
        rows = truncate_metrics(run_dir / "metrics.csv", meta["update"])
        start, elapsed = meta["chunks_done"], meta["wall_time"]
        print(f"Resuming {run_dir} after chunk {start}/{sizes['num_chunks']} (update "
              f"{meta['update']}, {count(meta['update'] * sizes['batch'])} env steps).")
    logger = RunLogger(config, sizes, run_dir, wandb_run, rows=rows)
    print(f"Compiling ({sizes['num_updates']} updates of {sizes['batch']} env steps, "
          f"{config['num_seeds']} seed(s), {sizes['num_chunks']} evaluations)...")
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
                                time.time() - logger.t0)
                save_params(state, config, run_dir)
    except FloatingPointError as e:  # divergence, after the metrics so far are written
        raise SystemExit(str(e)) from None
    wall = time.time() - logger.t0
    last = [r for r in logger.rows if r["update"] == sizes["num_updates"]]
    finals = np.array([r["eval_return"] for r in last])
    env_steps = sizes["num_updates"] * sizes["batch"]
    summary = dict(algorithm=ALGORITHM, env=config["env"], seeds=[r["seed"] for r in last],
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
    print(f"Final eval return {summary['final_eval_mean']:.2f} ± {summary['final_eval_std']:.2f} "
          f"({len(finals)} seed(s)) after {wall:.0f}s; outputs in {run_dir}")
    if wandb_run is not None:
        wandb_run.summary.update(summary)
        wandb_run.finish()
    return summary


# ----------------------------------------------------------------------------------------------
# Using a run directory: evaluation, learning curve
# ----------------------------------------------------------------------------------------------


def load_run(run_dir: Path, env=None):
    """A run directory's config, a Trainer for it and the latest Q-network parameters per seed:
    [(seed, params)] from params_seed<N>.safetensors (rewritten with every checkpoint)."""
    from flax.traverse_util import unflatten_dict
    from safetensors.numpy import load_file

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").exists():
        raise ConfigError(f"{run_dir} is not a run directory of this script (no config.yaml); "
                          f"pass run_dir=<a directory that pqn_minatar.py trained in>.")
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
        params.append((int(path.stem.removeprefix("params_seed")), {"params": tree["q"]}))
    config["parallel"] = {**config["parallel"], "num_devices": 1, "distributed": False}
    return config, make_trainer(config, env), params


def evaluate_run(run_dir: Path, episodes: int, env=None) -> dict:
    """Mean ± std of the undiscounted return over `episodes` episodes of the greedy policy, per
    seed of the run (eval RNG = the seed); writes eval.json."""
    if not (isinstance(episodes, int) and episodes > 0):
        raise ConfigError(f"eval.episodes must be a positive integer, got {episodes!r}.")
    config, trainer, params = load_run(run_dir, env)
    evaluate = jax.jit(trainer.evaluate, static_argnums=2)
    per_seed = []
    for seed, q_params in params:
        returns = np.asarray(evaluate(q_params, jax.random.PRNGKey(seed), episodes))
        per_seed.append(dict(seed=seed, mean=float(returns.mean()), std=float(returns.std()),
                             returns=returns.tolist()))
        print(f"[{config['env']}] seed {seed}: eval return {returns.mean():.2f} ± "
              f"{returns.std():.2f} over {episodes} episodes")
    means = np.array([r["mean"] for r in per_seed])
    result = dict(env=config["env"], episodes=episodes, mean=float(means.mean()),
                  std_over_seeds=float(means.std()), seeds=per_seed)
    (Path(run_dir) / "eval.json").write_text(json.dumps(result, indent=2))
    print(f"Mean over {len(per_seed)} seed(s): {result['mean']:.2f} ± "
          f"{result['std_over_seeds']:.2f}; written to {Path(run_dir) / 'eval.json'}")
    return result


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
    game = read_yaml(run_dir / "config.yaml").get("env", run_dir.name)
    fig.suptitle(f"{game}: greedy policy, {len(seeds)} seed(s)")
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

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="pqn_minatar")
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
                run(config, run_dir)
            elif mode == "eval":
                evaluate_run(run_dir, config["eval"]["episodes"])
            elif mode == "plot":
                print(f"Wrote {plot_run(run_dir)}")
            else:
                raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}.")
        except ConfigError as e:
            raise SystemExit(str(e)) from None

    sys.argv[1:] = expand_resume(sys.argv[1:])
    main()
