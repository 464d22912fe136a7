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
and schedules, `make_train` (one jitted function: lax.scan over evaluation chunks, each chunk
vmapped over seeds of a lax.scan over updates -- rollout scan, target scan, epochs x minibatches
scans -- then a greedy evaluation on separate envs), logging and `main`.

Several devices (`parallel.mode`): `data` splits every seed's envs over the devices with
shard_map, each device rolls out and computes targets for its envs, and gradients (and the
logged statistics) are averaged across devices, so all devices hold identical parameters and
the result equals a one-device run of the same global batch; `seeds` places the vmapped seeds
on different devices instead. One device runs the same code on a one-device mesh.

    python purejaxql/pqn_minatar.py env=Breakout-MinAtar
    python purejaxql/pqn_minatar.py env=Asterix-MinAtar num_seeds=10 alg.lr=1e-3
    python purejaxql/pqn_minatar.py -m env=Breakout-MinAtar,Freeway-MinAtar seed=0,1,2
    python purejaxql/pqn_minatar.py parallel.mode=seeds num_seeds=8   # seeds over all GPUs
"""

import csv
import json
import time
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
    for key in ("num_seeds", "num_evals"):
        if not (isinstance(config[key], int) and config[key] > 0):
            raise ConfigError(f"{key} must be a positive integer, got {config[key]!r}.")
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


def make_train(config: dict, log_fn: Callable | None = None, env=None):
    """Return `train(rng) -> (final TrainState per seed, metrics [chunks, seeds])`, jit-able.

    `env`, a (gymnax env, env params) pair, replaces the game named by config['env'] (for tests).
    `log_fn(chunk, metrics)` is called on the host after every chunk.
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
    eval_env = VecEnv(game, game_params, alg["num_eval_envs"],
                      EnvSplit(alg["num_eval_envs"] // n_split, n_split))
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
        return TrainState(params, tx.init(params), train_env.reset(k_env), jnp.asarray(0), rng)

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

    def evaluate(params, rng):
        """Mean undiscounted return of one greedy episode per eval env (at most the time limit)."""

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
        return across_devices(ret.mean())

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def run_chunk(ts: TrainState):
        ts, m = jax.lax.scan(update_step, ts, None, sizes["updates_per_chunk"])
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        metrics = {k: m[k].mean() for k in ("td_loss", "q_mean", "target_mean")}
        metrics.update(
            eval_return=evaluate(ts.params, k_eval),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(), epsilon=m["epsilon"][-1],
            lr=lr(ts.update * alg["num_epochs"] * alg["num_minibatches"]),
            finite_loss=jnp.isfinite(m["td_loss"]).all(),
            finite_params=finite(ts.params),
        )
        return ts, metrics

    # Where the [seeds, ...] arrays live: data-parallel, everything is replicated but the env
    # states, split along their env axis; seeds-parallel, every array is split along its seeds.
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
    chunk_all = shard(jax.vmap(run_chunk), in_specs=(state_spec,), out_specs=(state_spec, metric_spec))

    def train(rng):
        ts = init_all(jax.random.split(rng, config["num_seeds"]))

        def chunk(ts, i):
            ts, metrics = chunk_all(ts)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return ts, metrics

        return jax.lax.scan(chunk, ts, jnp.arange(sizes["num_chunks"]))

    return train


# ----------------------------------------------------------------------------------------------
# Logging, run directory, main
# ----------------------------------------------------------------------------------------------

METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "train_episodes", "td_loss", "q_mean", "target_mean", "epsilon", "lr"]
FINITE_CHECKS = [("finite_loss", "TD loss"), ("finite_params", "Q-network parameters")]


def count(n: float) -> str:
    for unit, size in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= size:
            return f"{n / size:.2f}{unit}"
    return f"{n:.0f}"


class RunLogger:
    """Host-side callback: writes one metrics row per seed per chunk, prints a progress line,
    logs to wandb if enabled, and stops the run on NaN/Inf after saving what was logged."""

    def __init__(self, config, sizes, run_dir: Path | None, wandb_run=None, print_fn=print):
        self.config, self.sizes, self.wandb, self.print = config, sizes, wandb_run, print_fn
        self.path = None if run_dir is None else Path(run_dir) / "metrics.csv"
        self.rows, self.t0 = [], None
        if self.path is not None:
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(METRIC_FIELDS)

    def start(self):
        self.t0 = time.time()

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


def save_final(ts: TrainState, config: dict, run_dir: Path) -> list[Path]:
    """Q-network parameters, one safetensors file per seed (keys like q/Conv_0/kernel)."""
    from flax.core import unfreeze
    from flax.traverse_util import flatten_dict
    from safetensors.numpy import save_file

    from jax.experimental.multihost_utils import process_allgather

    all_params = process_allgather(ts.params, tiled=True)  # numpy, also across hosts
    paths = []
    for i in range(config["num_seeds"]):
        params = unfreeze(jax.tree.map(lambda x: np.asarray(x[i]), all_params))["params"]
        tensors = {f"q/{k}": np.ascontiguousarray(v)
                   for k, v in flatten_dict(params, sep="/").items()}
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path))
        paths.append(path)
    return paths


def run(config: dict, run_dir: Path) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, params and summary.json."""
    import yaml

    validate(config)
    if config["parallel"]["distributed"]:  # one process per host, all running this same command
        par = config["parallel"]
        jax.distributed.initialize(par.get("coordinator_address"), par.get("num_processes"),
                                   par.get("process_id"))
        print(f"Process {jax.process_index()} of {jax.process_count()}: "
              f"{jax.local_device_count()} local of {jax.device_count()} devices.")
        if jax.process_index() != 0:  # only the first process writes the run directory
            run_dir = run_dir / f"process{jax.process_index()}"
    run_dir.mkdir(parents=True, exist_ok=True)
    if jax.default_backend() == "cpu":
        print("No GPU found: JAX runs on the CPU, where a full-size MinAtar run takes hours "
              "(running anyway).")
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    wandb_run = None
    if config["wandb"]["mode"] != "disabled":
        try:
            import wandb
        except ImportError as e:
            raise ConfigError("wandb.mode is not 'disabled' but wandb is not installed; "
                              "pip install 'purejaxql[wandb]' or set wandb.mode=disabled.") from e
        wandb_run = wandb.init(project=config["wandb"]["project"], entity=config["wandb"]["entity"],
                               mode=config["wandb"]["mode"], config=config, dir=str(run_dir),
                               name=f"pqn_{config['env']}_s{config['seed']}")
    sizes = schedule_sizes(config)
    logger = RunLogger(config, sizes, run_dir, wandb_run)
    train = make_train(config, log_fn=logger)
    print(f"Compiling ({sizes['num_updates']} updates of {sizes['batch']} env steps, "
          f"{config['num_seeds']} seed(s), {sizes['num_chunks']} evaluations)...")
    t = time.time()
    compiled = jax.jit(train).lower(jax.random.PRNGKey(config["seed"])).compile()
    print(f"Compiled in {time.time() - t:.0f}s; training.")
    logger.start()
    try:
        ts, _ = jax.block_until_ready(compiled(jax.random.PRNGKey(config["seed"])))
    except Exception as e:  # a callback error (e.g. divergence) arrives wrapped by XLA
        message = str(e)
        if "Training diverged" in message:
            first = message[message.index("Training diverged"):].splitlines()[0]
            raise SystemExit(first) from None
        raise
    wall = time.time() - logger.t0
    save_final(ts, config, run_dir)
    last = [r for r in logger.rows if r["update"] == sizes["num_updates"]]
    finals = np.array([r["eval_return"] for r in last])
    env_steps = sizes["num_updates"] * sizes["batch"]
    summary = dict(env=config["env"], seeds=[r["seed"] for r in last],
                   final_eval_return=finals.tolist(), final_eval_mean=float(finals.mean()),
                   final_eval_std=float(finals.std()), env_steps=env_steps,
                   train_seconds=wall, compile_seconds=logger.t0 - t,
                   steps_per_second=env_steps * config["num_seeds"] / wall,
                   device=str(jax.devices()[0].device_kind), backend=jax.default_backend(),
                   num_devices=len(select_devices(config)),
                   parallel_mode=config["parallel"]["mode"])
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"Final eval return {summary['final_eval_mean']:.2f} ± {summary['final_eval_std']:.2f} "
          f"({len(finals)} seed(s)) after {wall:.0f}s; outputs in {run_dir}")
    if wandb_run is not None:
        wandb_run.summary.update(summary)
        wandb_run.finish()
    return summary


def config_from_hydra(cfg) -> dict:
    from omegaconf import OmegaConf

    config = OmegaConf.to_container(cfg, resolve=True)
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="pqn_minatar")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        config = config_from_hydra(cfg)
        try:
            validate(config)
            run(config, Path(HydraConfig.get().runtime.output_dir))
        except ConfigError as e:
            raise SystemExit(str(e)) from None

    main()
