"""Double DQN for the MinAtar games of gymnax (discrete actions, 10x10xC binary images): the
replay-buffer baseline for pqn_minatar.py, in the same harness (games, environment wrapper,
greedy evaluation, run directory, metrics).

Double DQN (van Hasselt et al., 2016) on the DQN recipe (Mnih et al., 2015), with many
vectorised environments feeding one replay buffer:

  explore   epsilon-greedy in Q(s, .; theta), epsilon decays linearly from eps_start to eps_end
  store     each iteration, num_steps steps of num_envs envs go into a replay buffer that keeps
            the last buffer_size transitions (s, a, r, s', terminated, truncated); s' is the true
            next state, also where the episode ended (flashbax item buffer)
  target    y = r + gamma * (1 - term) * Q(s', argmax_a Q(s', a; theta); theta_target)
            (double: the online network picks the action, the target network values it; a
            time-limit end bootstraps from s', alg.truncation=terminal to not)
  loss      Huber(Q(s, a; theta) - y) (alg.loss=mse for 0.5 * squared error), num_grad_steps
            gradient steps on uniformly sampled minibatches per iteration once learning started
  target    theta_target <- tau * theta + (1 - tau) * theta_target every target_update_interval
  network   gradient steps (tau = 1: the classic hard copy; tau < 1 with interval 1: Polyak).

The file reads top to bottom: games and validation, the Q-network, the environment wrapper
(auto-reset that keeps the true final observation, own time limit), Double-DQN targets, losses
and schedules, the replay buffer, `make_train` (one jitted function: lax.scan over evaluation
chunks, each chunk vmapped over seeds of a lax.scan over iterations -- rollout scan, buffer add,
a lax.scan of gradient steps -- then a greedy evaluation on separate envs), logging and `main`.

    python purejaxql/dqn_minatar.py env=Breakout-MinAtar
    python purejaxql/dqn_minatar.py env=Asterix-MinAtar num_seeds=4 alg.lr=1e-4
    python purejaxql/dqn_minatar.py -m env=Breakout-MinAtar,Freeway-MinAtar seed=0,1,2
"""

import csv
import json
import math
import time
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple

import flashbax as fbx
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

ALGORITHM = "dqn_minatar"
CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
GAMES = ("Breakout-MinAtar", "Asterix-MinAtar", "Freeway-MinAtar", "SpaceInvaders-MinAtar")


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
    for key in ("num_envs", "num_steps", "num_grad_steps", "batch_size", "buffer_size",
                "target_update_interval", "num_eval_envs", "conv_filters", "conv_kernel",
                "hidden", "total_timesteps"):
        if not (isinstance(alg[key], (int, float)) and alg[key] > 0):
            raise ConfigError(f"alg.{key} must be a positive number, got {alg[key]!r}.")
    for key in ("num_seeds", "num_evals"):
        if not (isinstance(config[key], int) and config[key] > 0):
            raise ConfigError(f"{key} must be a positive integer, got {config[key]!r}.")
    batch = alg["num_envs"] * alg["num_steps"]
    if alg["total_timesteps"] < batch:
        raise ConfigError(
            f"alg.total_timesteps = {alg['total_timesteps']:.0f} is smaller than one iteration "
            f"(alg.num_envs * alg.num_steps = {batch} env steps); raise it or shrink the batch."
        )
    if alg["batch_size"] > alg["buffer_size"]:
        raise ConfigError(
            f"alg.batch_size = {alg['batch_size']} is larger than alg.buffer_size = "
            f"{alg['buffer_size']}; a minibatch cannot exceed the replay buffer."
        )
    if batch > alg["buffer_size"]:
        raise ConfigError(
            f"alg.num_envs * alg.num_steps = {batch} transitions per iteration do not fit in "
            f"alg.buffer_size = {alg['buffer_size']}; raise the buffer or shrink the batch."
        )
    if not (isinstance(alg["learning_starts"], (int, float)) and alg["learning_starts"] >= 0):
        raise ConfigError(f"alg.learning_starts must be >= 0, got {alg['learning_starts']!r}.")
    if first_learning_iteration(alg) >= int(alg["total_timesteps"]) // batch:
        raise ConfigError(
            f"alg.learning_starts = {alg['learning_starts']:.0f} (or alg.batch_size) leaves no "
            f"gradient steps within alg.total_timesteps = {alg['total_timesteps']:.0f}; lower it "
            f"or train longer."
        )
    if not 0.0 < alg["tau"] <= 1.0:
        raise ConfigError(f"alg.tau must lie in (0, 1], got {alg['tau']!r}.")
    if alg["loss"] not in ("huber", "mse"):
        raise ConfigError(f"alg.loss must be 'huber' or 'mse', got {alg['loss']!r}.")
    if alg["truncation"] not in ("bootstrap", "terminal"):
        raise ConfigError(
            f"alg.truncation must be 'bootstrap' or 'terminal', got {alg['truncation']!r}."
        )
    if not 0.0 < alg["eps_decay_fraction"] <= 1.0:
        raise ConfigError("alg.eps_decay_fraction must lie in (0, 1].")


def first_learning_iteration(alg: dict) -> int:
    """Index of the first iteration with gradient steps: the first after which the buffer holds
    at least max(learning_starts, batch_size) transitions."""
    per_iteration = alg["num_envs"] * alg["num_steps"]
    return max(math.ceil(max(alg["learning_starts"], alg["batch_size"]) / per_iteration) - 1, 0)


def make_game(name: str):
    """gymnax env and its default params (params.max_steps_in_episode is the time limit)."""
    import gymnax

    check_env_name(name)
    return gymnax.make(name)


# ----------------------------------------------------------------------------------------------
# Q-network: conv -> ReLU -> dense -> ReLU -> Q-values (LayerNorm optional)
# ----------------------------------------------------------------------------------------------


class QNetwork(nn.Module):
    """The MinAtar paper's DQN network (Young & Tian, 2019): one 'VALID' 3x3 conv with 16 filters
    and one hidden dense layer of 128, ReLU after each, a linear head with one output per action.
    He-normal init as in pqn_minatar.py; `layer_norm` adds PQN's LayerNorm after both layers (off
    by default: plain DQN has none)."""

    num_actions: int
    filters: int = 16
    kernel: int = 3
    hidden: int = 128
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs):
        init = nn.initializers.he_normal()
        norm = nn.LayerNorm if self.layer_norm else (lambda: (lambda x: x))
        x = nn.Conv(self.filters, (self.kernel, self.kernel), padding="VALID", kernel_init=init)(obs)
        x = nn.relu(norm()(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        x = nn.relu(norm()(nn.Dense(self.hidden, kernel_init=init)(x)))
        return nn.Dense(self.num_actions)(x)


# ----------------------------------------------------------------------------------------------
# Vectorised environment with auto-reset that keeps the true final observation
# ----------------------------------------------------------------------------------------------
# The same wrapper as in pqn_minatar.py (duplicated on purpose: each script stands alone).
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
    """Batched reset/step over `num_envs` copies of a gymnax env, observations as float32."""

    def __init__(self, env, params, num_envs: int):
        self.env, self.params, self.num_envs = env, params, num_envs
        self.max_steps = int(params.max_steps_in_episode)
        self._reset = jax.vmap(env.reset_env, in_axes=(0, None))
        self._step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))

    def reset(self, rng) -> EnvState:
        obs, inner = self._reset(jax.random.split(rng, self.num_envs), self.params)
        zeros = jnp.zeros(self.num_envs)
        return EnvState(inner, obs.astype(jnp.float32), zeros.astype(jnp.int32), zeros)

    def step(self, state: EnvState, action, rng) -> tuple[EnvState, Step]:
        k_step, k_reset = jax.random.split(rng)
        out = self._step(jax.random.split(k_step, self.num_envs), state.inner, action, self.params)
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
        reset_obs, reset_inner = self._reset(jax.random.split(k_reset, self.num_envs), self.params)

        def where_done(a, b):
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        obs = where_done(reset_obs.astype(jnp.float32), next_obs)
        inner = jax.tree.map(where_done, reset_inner, inner)
        new_state = EnvState(inner, obs, jnp.where(done, 0, steps), jnp.where(done, 0.0, ep_return))
        return new_state, Step(obs, next_obs, reward, terminated, truncated,
                               jnp.where(done, ep_return, 0.0))


# ----------------------------------------------------------------------------------------------
# Double-DQN targets
# ----------------------------------------------------------------------------------------------


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array  # the true next observation, also where the episode ended
    terminated: jax.Array
    truncated: jax.Array


def double_q_targets(rewards, next_q_online, next_q_target, terminal, gamma):
    """Double-DQN targets of a batch, rewards/terminal [B], Q-values of s' [B, A]:

        y = r + gamma * (1 - terminal) * Q_target(s', argmax_a Q_online(s', a))

    Passing next_q_online = next_q_target gives the plain DQN target r + gamma * max_a Q_target.
    """
    best = jnp.argmax(next_q_online, axis=-1)
    next_value = jnp.take_along_axis(next_q_target, best[:, None], axis=-1)[:, 0]
    return rewards + gamma * (1.0 - terminal.astype(jnp.float32)) * next_value


def batch_targets(q_online, q_target, batch: Transition, gamma, truncation="bootstrap",
                  double=True):
    """Targets [B] of a sampled batch; q_online/q_target map observations to Q-values [B, A].
    A time-limit end bootstraps from the true next observation unless truncation='terminal';
    double=False uses the target network for both choosing and valuing (DQN)."""
    terminal = batch.terminated | batch.truncated if truncation == "terminal" else batch.terminated
    next_q_target = q_target(batch.next_obs)
    next_q_online = q_online(batch.next_obs) if double else next_q_target
    return double_q_targets(batch.reward, next_q_online, next_q_target, terminal, gamma)


# ----------------------------------------------------------------------------------------------
# Losses and schedules
# ----------------------------------------------------------------------------------------------


def td_loss(q_values, actions, targets, kind="huber"):
    """Mean TD loss over the batch and the chosen Q-values; q_values [B, A], actions/targets [B].
    'huber': 0.5 d^2 for |d| <= 1, |d| - 0.5 beyond (DQN's error clipping); 'mse': 0.5 d^2."""
    q = jnp.take_along_axis(q_values, actions[:, None], axis=-1)[:, 0]
    d = q - targets
    if kind == "huber":
        return optax.huber_loss(d, delta=1.0).mean(), q
    return 0.5 * jnp.mean(d ** 2), q


def epsilon(progress, start, end, decay_fraction):
    """Exploration epsilon, linear from start to end over the first decay_fraction of training."""
    return start + (end - start) * jnp.clip(progress / decay_fraction, 0.0, 1.0)


def eps_greedy(rng, q_values, eps):
    """Per row of q_values [N, A]: a uniformly random action with probability eps, else argmax."""
    k_explore, k_action = jax.random.split(rng)
    n, num_actions = q_values.shape
    random_action = jax.random.randint(k_action, (n,), 0, num_actions)
    return jnp.where(jax.random.uniform(k_explore, (n,)) < eps, random_action,
                     jnp.argmax(q_values, axis=-1))


def update_target(target_params, params, tau, do_update):
    """target <- tau * params + (1 - tau) * target where do_update, else unchanged."""
    return jax.tree.map(lambda t, p: jnp.where(do_update, tau * p + (1.0 - tau) * t, t),
                        target_params, params)


# ----------------------------------------------------------------------------------------------
# Replay buffer (flashbax)
# ----------------------------------------------------------------------------------------------


def make_buffer(buffer_size: int, batch_size: int):
    """flashbax item buffer: a circular buffer of the last `buffer_size` transitions, added in
    flat batches [n, ...] and sampled uniformly with replacement in batches of `batch_size`."""
    return fbx.make_item_buffer(max_length=buffer_size, min_length=1,
                                sample_batch_size=batch_size, add_batches=True)


def example_transition(obs_shape) -> Transition:
    """One transition with the dtypes the buffer stores (the shapes of a single item)."""
    obs = jnp.zeros(obs_shape, jnp.float32)
    no = jnp.zeros((), bool)
    return Transition(obs, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32), obs, no, no)


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


class TrainState(NamedTuple):
    params: Any
    target_params: Any
    opt_state: Any
    buffer_state: Any
    env_state: EnvState
    update: jax.Array  # iterations done
    grad_steps: jax.Array  # gradient steps done
    rng: jax.Array


def schedule_sizes(config: dict) -> dict:
    """Iterations ('updates'), evaluation chunks and batch sizes implied by the config."""
    alg = config["alg"]
    batch = alg["num_envs"] * alg["num_steps"]
    num_updates = int(alg["total_timesteps"]) // batch
    num_chunks = min(config["num_evals"], num_updates)
    updates_per_chunk = num_updates // num_chunks
    num_updates = num_chunks * updates_per_chunk
    first = first_learning_iteration(alg)
    return dict(batch=batch, num_chunks=num_chunks, updates_per_chunk=updates_per_chunk,
                num_updates=num_updates, first_learning_update=first,
                grad_steps=max(num_updates - first, 0) * alg["num_grad_steps"])


def seed_keys(seed, num_seeds: int):
    """One PRNG key per vmapped seed. Seed i of a `num_seeds` run is labelled `seed + i` in the
    metrics and trains from PRNGKey(seed + i), exactly as the single run `seed=seed+i` does."""
    if jnp.ndim(seed) != 0 or not jnp.issubdtype(jnp.result_type(seed), jnp.integer):
        # a PRNG key (as purejaxrl's train takes) would broadcast into extra seeds unnoticed
        raise TypeError(f"train(seed) takes one integer seed, e.g. train(0), but got a "
                        f"{jnp.result_type(seed)}{list(jnp.shape(seed))} value (the PRNG keys are "
                        f"made inside, one per seed).")
    return jax.vmap(jax.random.PRNGKey)(seed + jnp.arange(num_seeds))


def make_train(config: dict, log_fn: Callable | None = None, env=None):
    """Return `train(seed) -> (final TrainState per seed, metrics [chunks, seeds])`, jit-able.

    `env`, a (gymnax env, env params) pair, replaces the game named by config['env'] (for tests).
    `log_fn(chunk, metrics)` is called on the host after every chunk.
    """
    validate(config)
    alg = config["alg"]
    game, game_params = make_game(config["env"]) if env is None else env
    sizes = schedule_sizes(config)
    num_envs, num_steps = alg["num_envs"], alg["num_steps"]
    train_env = VecEnv(game, game_params, num_envs)
    eval_env = VecEnv(game, game_params, alg["num_eval_envs"])
    num_actions = game.action_space(game_params).n
    obs_shape = game.observation_space(game_params).shape

    network = QNetwork(num_actions, alg["conv_filters"], alg["conv_kernel"], alg["hidden"],
                       alg["layer_norm"])
    buffer = make_buffer(alg["buffer_size"], alg["batch_size"])
    lr = optax.linear_schedule(alg["lr"], alg["lr_end"], max(sizes["grad_steps"], 1))
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.adam(lr))
    gamma = alg["gamma"]

    def init(rng) -> TrainState:
        rng, k_net, k_env = jax.random.split(rng, 3)
        params = network.init(k_net, jnp.zeros(obs_shape))
        return TrainState(params, jax.tree.map(jnp.copy, params), tx.init(params),
                          buffer.init(example_transition(obs_shape)), train_env.reset(k_env),
                          jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32), rng)

    def loss_fn(params, batch: Transition, targets):
        loss, q = td_loss(network.apply(params, batch.obs), batch.action, targets, alg["loss"])
        return loss, q.mean()

    def grad_step(buffer_state, carry, rng):
        """One gradient step on a minibatch sampled from the buffer, then the target update."""
        params, target_params, opt_state, grad_steps = carry
        batch = buffer.sample(buffer_state, rng).experience
        targets = batch_targets(partial(network.apply, params),
                                partial(network.apply, target_params), batch, gamma,
                                alg["truncation"], alg["double"])
        (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, targets)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        grad_steps = grad_steps + 1
        target_params = update_target(target_params, params, alg["tau"],
                                      grad_steps % alg["target_update_interval"] == 0)
        return (params, target_params, opt_state, grad_steps), (loss, q_mean, targets.mean())

    def update_step(ts: TrainState, iteration):
        """One iteration: rollout, buffer add, gradient steps. `iteration` is the same for all
        seeds (not vmapped), so the learning-started test below stays a real branch."""
        eps = epsilon(iteration / sizes["num_updates"], alg["eps_start"], alg["eps_end"],
                      alg["eps_decay_fraction"])

        # 1. Rollout: num_steps steps in num_envs envs with the epsilon-greedy policy.
        def env_step(env_state, rng):
            k_act, k_env = jax.random.split(rng)
            action = eps_greedy(k_act, network.apply(ts.params, env_state.obs), eps)
            next_state, out = train_env.step(env_state, action, k_env)
            step = Transition(env_state.obs, action.astype(jnp.int32),
                              out.reward.astype(jnp.float32), out.next_obs, out.terminated,
                              out.truncated)
            return next_state, (step, out.episode_return)

        rng, k_roll, k_learn = jax.random.split(ts.rng, 3)
        env_state, (traj, episode_return) = jax.lax.scan(
            env_step, ts.env_state, jax.random.split(k_roll, num_steps))

        # 2. Into the replay buffer, as num_steps * num_envs items.
        buffer_state = buffer.add(
            ts.buffer_state, jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), traj))

        # 3. num_grad_steps gradient steps once the buffer holds enough transitions.
        def learn(carry):
            return jax.lax.scan(partial(grad_step, buffer_state), carry,
                                jax.random.split(k_learn, alg["num_grad_steps"]))

        def wait(carry):
            zeros = jnp.zeros(alg["num_grad_steps"])
            return carry, (zeros, zeros, zeros)

        carry = (ts.params, ts.target_params, ts.opt_state, ts.grad_steps)
        learning = iteration >= sizes["first_learning_update"]
        (params, target_params, opt_state, grad_steps), (loss, q_mean, target_mean) = (
            jax.lax.cond(learning, learn, wait, carry))

        done = traj.terminated | traj.truncated
        metrics = dict(td_loss=loss.mean(), q_mean=q_mean.mean(), target_mean=target_mean.mean(),
                       learning=learning, epsilon=eps, episodes=done.sum(),
                       return_sum=episode_return.sum())
        ts = TrainState(params, target_params, opt_state, buffer_state, env_state, ts.update + 1,
                        grad_steps, rng)
        return ts, metrics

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
        n = alg["num_eval_envs"]
        carry = (eval_env.reset(k_reset), jnp.zeros(n), jnp.ones(n, bool), jnp.asarray(0), rng)
        _, ret, _, _, _ = jax.lax.while_loop(cond, body, carry)
        return ret.mean()

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def run_chunk(ts: TrainState, chunk):
        first = chunk * sizes["updates_per_chunk"]
        ts, m = jax.lax.scan(update_step, ts, first + jnp.arange(sizes["updates_per_chunk"]))
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        # losses averaged over the iterations with gradient steps (NaN if the chunk had none)
        n_learn = m["learning"].sum()
        metrics = {k: (m[k] * m["learning"]).sum() / jnp.where(n_learn > 0, n_learn, jnp.nan)
                   for k in ("td_loss", "q_mean", "target_mean")}
        metrics.update(
            eval_return=evaluate(ts.params, k_eval),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(), epsilon=m["epsilon"][-1],
            lr=lr(ts.grad_steps),
            finite_loss=jnp.isfinite(m["td_loss"]).all(),
            finite_params=finite(ts.params),
        )
        return ts, metrics

    def train(seed):
        ts = jax.vmap(init)(seed_keys(seed, config["num_seeds"]))

        def chunk(ts, i):
            ts, metrics = jax.vmap(run_chunk, in_axes=(0, None))(ts, i)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return ts, metrics

        # the config's precision wherever train is traced (run() also sets it globally)
        with jax.default_matmul_precision(config["matmul_precision"]):
            return jax.lax.scan(chunk, ts, jnp.arange(sizes["num_chunks"]))

    return train


# ----------------------------------------------------------------------------------------------
# Logging, run directory, main
# ----------------------------------------------------------------------------------------------

# The same columns as pqn_minatar.py's metrics.csv.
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
    """Online Q-network parameters, one safetensors file per seed (keys like q/Conv_0/kernel)."""
    from flax.core import unfreeze
    from flax.traverse_util import flatten_dict
    from safetensors.numpy import save_file

    paths = []
    for i in range(config["num_seeds"]):
        params = unfreeze(jax.tree.map(lambda x: np.asarray(x[i]), ts.params))["params"]
        tensors = {f"q/{k}": np.ascontiguousarray(v)
                   for k, v in flatten_dict(params, sep="/").items()}
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path))
        paths.append(path)
    return paths


def run(config: dict, run_dir: Path) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, params and summary.json."""
    import yaml

    run_dir.mkdir(parents=True, exist_ok=True)
    validate(config)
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
                               name=f"dqn_{config['env']}_s{config['seed']}")
    sizes = schedule_sizes(config)
    logger = RunLogger(config, sizes, run_dir, wandb_run)
    train = make_train(config, log_fn=logger)
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    print(f"Compiling ({sizes['num_updates']} iterations of {sizes['batch']} env steps and "
          f"{config['alg']['num_grad_steps']} gradient step(s), {config['num_seeds']} seed(s), "
          f"{sizes['num_chunks']} evaluations)...")
    t = time.time()
    compiled = jax.jit(train).lower(config["seed"]).compile()
    print(f"Compiled in {time.time() - t:.0f}s; training.")
    logger.start()
    try:
        ts, _ = jax.block_until_ready(compiled(config["seed"]))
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
    # pqn_minatar.py's summary keys plus `algorithm`, which purejaxql/compare.py groups runs by
    summary = dict(algorithm=ALGORITHM, env=config["env"], seeds=[r["seed"] for r in last],
                   final_eval_return=finals.tolist(), final_eval_mean=float(finals.mean()),
                   final_eval_std=float(finals.std()), env_steps=env_steps,
                   train_seconds=wall, compile_seconds=logger.t0 - t,
                   steps_per_second=env_steps * config["num_seeds"] / wall,
                   device=str(jax.devices()[0].device_kind), backend=jax.default_backend())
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
    for key in ("total_timesteps", "buffer_size", "learning_starts"):
        config["alg"][key] = int(float(config["alg"][key]))
    return config


if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="dqn_minatar")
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
