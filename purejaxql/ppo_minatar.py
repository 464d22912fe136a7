"""PPO for the MinAtar games of gymnax (discrete actions, 10x10xC binary images): the on-policy
actor-critic baseline for pqn_minatar.py, in the same harness (games, environment wrapper,
evaluation on separate envs, run directory, metrics).

PPO (Schulman et al., 2017) as in purejaxrl's ppo.py, many vectorised environments, and GAE
(Schulman et al., 2016) that tells terminations from time-limit truncations:

  rollout   num_steps steps of num_envs envs, actions sampled from pi(.|s)
  GAE       delta_t = r_t + gamma * (1 - term_t) * V(s'_t) - V(s_t)     (s'_t the true next state)
            A_t = delta_t + gamma * lam * (1 - done_t) * A_{t+1},  value target A_t + V(s_t);
            a time-limit end bootstraps from V(s'_t) (alg.truncation=terminal to not)
  loss      -min(rho A, clip(rho, 1 - eps, 1 + eps) A)          (rho = pi(a|s) / pi_old(a|s),
            + vf_coef * 0.5 max((V - G)^2, (V_clip - G)^2)       A normalised per minibatch,
            - ent_coef * entropy(pi)                             V_clip = V_old + clip(V - V_old))
            several epochs of shuffled minibatches per rollout; Adam, lr annealed linearly.

The file reads top to bottom: games and validation, the actor-critic network, the environment
wrapper (auto-reset that keeps the true final observation, own time limit), GAE, the PPO loss
pieces, `make_train` (one jitted function: lax.scan over evaluation chunks, each chunk vmapped
over seeds of a lax.scan over updates -- rollout scan, GAE scan, epochs x minibatches scans --
then an evaluation on separate envs), logging and `main`.

    python purejaxql/ppo_minatar.py env=Breakout-MinAtar
    python purejaxql/ppo_minatar.py env=Asterix-MinAtar num_seeds=4 alg.torso=conv alg.hidden=[128]
    python purejaxql/ppo_minatar.py -m env=Breakout-MinAtar,Freeway-MinAtar seed=0,1,2
"""

import csv
import functools
import json
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

ALGORITHM = "ppo_minatar"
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
    for key in ("num_envs", "num_steps", "num_epochs", "num_minibatches", "num_eval_envs",
                "conv_filters", "conv_kernel", "clip_eps", "total_timesteps"):
        if not (isinstance(alg[key], (int, float)) and alg[key] > 0):
            raise ConfigError(f"alg.{key} must be a positive number, got {alg[key]!r}.")
    hidden = alg["hidden"]
    if not (isinstance(hidden, (list, tuple)) and all(isinstance(h, int) and h > 0 for h in hidden)):
        raise ConfigError(f"alg.hidden must be a list of positive layer widths, got {hidden!r}.")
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
    if alg["torso"] not in ("mlp", "conv"):
        raise ConfigError(f"alg.torso must be 'mlp' or 'conv', got {alg['torso']!r}.")
    if alg["eval_policy"] not in ("sample", "greedy"):
        raise ConfigError(
            f"alg.eval_policy must be 'sample' or 'greedy', got {alg['eval_policy']!r}."
        )
    if alg["truncation"] not in ("bootstrap", "terminal"):
        raise ConfigError(
            f"alg.truncation must be 'bootstrap' or 'terminal', got {alg['truncation']!r}."
        )


def make_game(name: str):
    """gymnax env and its default params (params.max_steps_in_episode is the time limit)."""
    import gymnax

    check_env_name(name)
    return gymnax.make(name)


# ----------------------------------------------------------------------------------------------
# Actor-critic network: separate actor and critic, each [conv ->] dense layers -> head
# ----------------------------------------------------------------------------------------------


class Torso(nn.Module):
    """torso='mlp': dense layers on the flattened image (purejaxrl's MinAtar PPO: 2 x 64, ReLU);
    'conv': one 'VALID' conv with ReLU first (PQN authors' PPO baseline: 16 3x3 filters, then
    one dense layer of 128). Orthogonal init with gain sqrt(2), zero biases, as in purejaxrl."""

    torso: str = "mlp"
    hidden: Sequence[int] = (64, 64)
    filters: int = 16
    kernel: int = 3

    @nn.compact
    def __call__(self, obs):
        init, zeros = nn.initializers.orthogonal(np.sqrt(2)), nn.initializers.zeros
        x = obs
        if self.torso == "conv":
            x = nn.Conv(self.filters, (self.kernel, self.kernel), padding="VALID",
                        kernel_init=init, bias_init=zeros)(x)
            x = nn.relu(x)
        x = x.reshape(x.shape[:-3] + (-1,))
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, kernel_init=init, bias_init=zeros)(x))
        return x


class ActorCritic(nn.Module):
    """Returns (logits [..., A], value [...]); actor and critic share nothing (purejaxrl). Head
    init: orthogonal gain 0.01 for the logits, 1.0 for the value."""

    num_actions: int
    torso: str = "mlp"
    hidden: Sequence[int] = (64, 64)
    filters: int = 16
    kernel: int = 3

    @nn.compact
    def __call__(self, obs):
        zeros = nn.initializers.zeros
        torso = functools.partial(Torso, self.torso, tuple(self.hidden), self.filters, self.kernel)
        a = torso(name="actor")(obs)
        logits = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(0.01),
                          bias_init=zeros, name="actor_head")(a)
        c = torso(name="critic")(obs)
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), bias_init=zeros,
                         name="critic_head")(c)
        return logits, value[..., 0]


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
# Generalised advantage estimation
# ----------------------------------------------------------------------------------------------


def gae(rewards, values, next_values, terminal, done, gamma, lam):
    """Advantages and value targets [T, N] of a rollout, all arrays [T, N]:

        delta_t = r_t + gamma * (1 - terminal_t) * V(s'_t) - V(s_t)
        A_t     = delta_t + gamma * lam * (1 - done_t) * A_{t+1},   A_T = 0

    V(s'_t) is the value of the true next state: where the episode goes on it is V(s_{t+1}), at a
    time-limit end it is the value of the final observation, and at the last step of the rollout
    it bootstraps the rest. done_t (terminated or truncated) cuts the trace: s_{t+1} belongs to a
    new episode. Value targets are A_t + V(s_t).
    """

    def backward(next_adv, x):
        r, v, nv, term, d = x
        delta = r + gamma * (1.0 - term) * nv - v
        adv = delta + gamma * lam * (1.0 - d) * next_adv
        return adv, adv

    xs = (rewards, values, next_values, terminal.astype(jnp.float32), done.astype(jnp.float32))
    _, advantages = jax.lax.scan(backward, jnp.zeros_like(values[-1]), xs, reverse=True)
    return advantages, advantages + values


def rollout_advantages(value_fn, traj, gamma, lam, truncation="bootstrap"):
    """Advantages and value targets [T, N] of a rollout `traj` (a Transition, below, with [T, N]
    leading axes): V(s_t) as recorded at collection, V(s'_t) = value_fn of the true next
    observations (one batched pass); truncation='terminal' treats a time-limit end like a
    termination (no bootstrap)."""
    done = traj.terminated | traj.truncated
    terminal = done if truncation == "terminal" else traj.terminated
    return gae(traj.reward, traj.value, value_fn(traj.next_obs), terminal, done, gamma, lam)


# ----------------------------------------------------------------------------------------------
# PPO loss pieces
# ----------------------------------------------------------------------------------------------


def log_prob_of(logits, actions):
    """log pi(a|s) of a categorical policy; logits [B, A], actions [B]."""
    return jnp.take_along_axis(jax.nn.log_softmax(logits), actions[:, None], axis=-1)[:, 0]


def categorical_entropy(logits):
    """-sum_a pi(a) log pi(a) per row of logits [B, A]."""
    log_p = jax.nn.log_softmax(logits)
    return -jnp.sum(jnp.exp(log_p) * log_p, axis=-1)


def normalise(x, eps=1e-8):
    """(x - mean) / (std + eps) over the batch (the advantages of one minibatch)."""
    return (x - x.mean()) / (x.std() + eps)


def clipped_surrogate(ratio, advantages, clip_eps):
    """PPO's actor loss: -mean min(rho A, clip(rho, 1 - eps, 1 + eps) A)."""
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))


def clipped_value_loss(values, old_values, targets, clip_eps):
    """purejaxrl's value loss: 0.5 * mean max((V - G)^2, (V_old + clip(V - V_old, +-eps) - G)^2)."""
    clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    return 0.5 * jnp.mean(jnp.maximum((values - targets) ** 2, (clipped - targets) ** 2))


def ppo_loss(logits, values, actions, old_log_probs, old_values, advantages, targets,
             clip_eps, vf_coef, ent_coef):
    """Total loss actor + vf_coef * value - ent_coef * entropy on a minibatch, and its pieces
    (plus approx_kl, the k3 estimate mean((rho - 1) - log rho), and the fraction of clipped
    ratios); advantages are normalised over the minibatch here."""
    log_ratio = log_prob_of(logits, actions) - old_log_probs
    ratio = jnp.exp(log_ratio)
    actor = clipped_surrogate(ratio, normalise(advantages), clip_eps)
    value = clipped_value_loss(values, old_values, targets, clip_eps)
    entropy = categorical_entropy(logits).mean()
    total = actor + vf_coef * value - ent_coef * entropy
    return total, dict(total_loss=total, actor_loss=actor, value_loss=value, entropy=entropy,
                       approx_kl=jnp.mean((ratio - 1.0) - log_ratio),
                       clip_frac=jnp.mean(jnp.abs(ratio - 1.0) > clip_eps))


def lr_schedule(lr, num_updates, grad_steps_per_update, anneal=True):
    """purejaxrl's schedule: lr * (1 - update / num_updates), constant within an update."""
    if not anneal:
        return lambda count: jnp.asarray(lr, jnp.float32)
    return lambda count: lr * (1.0 - (count // grad_steps_per_update) / num_updates)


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
    value: jax.Array  # V(s_t) at collection time
    log_prob: jax.Array  # log pi_old(a_t|s_t)


def schedule_sizes(config: dict) -> dict:
    """Updates, evaluation chunks and batch sizes implied by the config."""
    alg = config["alg"]
    batch = alg["num_envs"] * alg["num_steps"]
    num_updates = int(alg["total_timesteps"]) // batch
    num_chunks = min(config["num_evals"], num_updates)
    updates_per_chunk = num_updates // num_chunks
    return dict(batch=batch, minibatch=batch // alg["num_minibatches"], num_chunks=num_chunks,
                updates_per_chunk=updates_per_chunk, num_updates=num_chunks * updates_per_chunk)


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

    network = ActorCritic(num_actions, alg["torso"], tuple(alg["hidden"]), alg["conv_filters"],
                          alg["conv_kernel"])
    grad_steps_per_update = alg["num_epochs"] * alg["num_minibatches"]
    lr = lr_schedule(alg["lr"], sizes["num_updates"], grad_steps_per_update, alg["anneal_lr"])
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]),
                     optax.adam(lr, eps=1e-5))
    gamma, lam, clip_eps = alg["gamma"], alg["gae_lambda"], alg["clip_eps"]

    def init_params(rng):
        _, k_net, _ = jax.random.split(rng, 3)
        return network.init(k_net, jnp.zeros(obs_shape))

    def init(rng, params) -> TrainState:
        rng, _, k_env = jax.random.split(rng, 3)
        return TrainState(params, tx.init(params), train_env.reset(k_env), jnp.asarray(0), rng)

    def update_step(ts: TrainState, _):
        # 1. Rollout: num_steps steps in num_envs envs, actions sampled from the policy.
        def env_step(env_state, rng):
            k_act, k_env = jax.random.split(rng)
            logits, value = network.apply(ts.params, env_state.obs)
            action = jax.random.categorical(k_act, logits)
            next_state, out = train_env.step(env_state, action, k_env)
            return next_state, Transition(env_state.obs, action, out.reward, out.next_obs,
                                          out.terminated, out.truncated, out.episode_return,
                                          value, log_prob_of(logits, action))

        rng, k_roll, k_perm = jax.random.split(ts.rng, 3)
        env_state, traj = jax.lax.scan(env_step, ts.env_state, jax.random.split(k_roll, num_steps))

        # 2. GAE with V of the true next states, computed once per rollout.
        advantages, targets = rollout_advantages(lambda o: network.apply(ts.params, o)[1], traj,
                                                 gamma, lam, alg["truncation"])
        done = traj.terminated | traj.truncated

        # 3. Several epochs of shuffled minibatch updates.
        def loss_fn(params, mb):
            logits, values = network.apply(params, mb["obs"])
            return ppo_loss(logits, values, mb["action"], mb["log_prob"], mb["value"],
                            mb["advantage"], mb["target"], clip_eps, alg["vf_coef"],
                            alg["ent_coef"])

        def minibatch_step(carry, mb):
            params, opt_state = carry
            (_, pieces), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), pieces

        batch = {"obs": traj.obs, "action": traj.action, "log_prob": traj.log_prob,
                 "value": traj.value, "advantage": advantages, "target": targets}
        batch = jax.tree.map(lambda x: x.reshape((sizes["batch"],) + x.shape[2:]), batch)

        def epoch(carry, rng):
            perm = jax.random.permutation(rng, sizes["batch"])
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((alg["num_minibatches"], -1) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, mbs)

        (params, opt_state), pieces = jax.lax.scan(
            epoch, (ts.params, ts.opt_state), jax.random.split(k_perm, alg["num_epochs"]))

        metrics = {k: v.mean() for k, v in pieces.items()}
        metrics.update(finite_loss=jnp.isfinite(pieces["total_loss"]).all(),
                       episodes=done.sum(), return_sum=traj.episode_return.sum())
        return TrainState(params, opt_state, env_state, ts.update + 1, rng), metrics

    def evaluate(params, rng):
        """Mean undiscounted return of one episode per eval env (at most the time limit), actions
        sampled from the policy (eval_policy=sample) or its most likely one (greedy)."""

        def cond(carry):
            _, _, alive, t, _ = carry
            return alive.any() & (t < eval_env.max_steps)

        def body(carry):
            env_state, ret, alive, t, rng = carry
            rng, k_act, k_env = jax.random.split(rng, 3)
            logits, _ = network.apply(params, env_state.obs)
            if alg["eval_policy"] == "greedy":
                action = jnp.argmax(logits, axis=-1)
            else:
                action = jax.random.categorical(k_act, logits)
            env_state, out = eval_env.step(env_state, action, k_env)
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

    def run_chunk(ts: TrainState):
        ts, m = jax.lax.scan(update_step, ts, None, sizes["updates_per_chunk"])
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        metrics = {k: m[k].mean() for k in ("total_loss", "actor_loss", "value_loss", "entropy",
                                            "approx_kl", "clip_frac")}
        metrics.update(
            eval_return=evaluate(ts.params, k_eval),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(),
            lr=lr(ts.update * grad_steps_per_update),
            finite_loss=m["finite_loss"].all(),
            finite_params=finite(ts.params),
        )
        return ts, metrics

    def train(seed):
        rngs = seed_keys(seed, config["num_seeds"])
        # The orthogonal init runs a QR decomposition. vmapped over seeds it would be one batched
        # QR, which jaxlib's CPU backend can deadlock on (its LAPACK kernel waits for tasks on a
        # thread pool that it occupies itself; seen on 2 cores), so each seed's parameters are
        # drawn in turn (lax.map); everything else is vmapped.
        ts = jax.vmap(init)(rngs, jax.lax.map(init_params, rngs))

        def chunk(ts, i):
            ts, metrics = jax.vmap(run_chunk)(ts)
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

# pqn_minatar.py's metrics.csv columns up to train_episodes (all that purejaxql/compare.py reads),
# then PPO's own losses and statistics in place of PQN's TD loss, Q-values and epsilon.
METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "train_episodes", "total_loss", "actor_loss", "value_loss", "entropy",
                 "approx_kl", "clip_frac", "lr"]
FINITE_CHECKS = [("finite_loss", "PPO loss"), ("finite_params", "actor-critic parameters")]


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
    """Actor-critic parameters, one safetensors file per seed (keys like ac/actor/Dense_0/kernel,
    ac/critic_head/bias)."""
    from flax.core import unfreeze
    from flax.traverse_util import flatten_dict
    from safetensors.numpy import save_file

    paths = []
    for i in range(config["num_seeds"]):
        params = unfreeze(jax.tree.map(lambda x: np.asarray(x[i]), ts.params))["params"]
        tensors = {f"ac/{k}": np.ascontiguousarray(v)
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
                               name=f"ppo_{config['env']}_s{config['seed']}")
    sizes = schedule_sizes(config)
    logger = RunLogger(config, sizes, run_dir, wandb_run)
    train = make_train(config, log_fn=logger)
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    print(f"Compiling ({sizes['num_updates']} updates of {sizes['batch']} env steps, "
          f"{config['num_seeds']} seed(s), {sizes['num_chunks']} evaluations)...")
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
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="ppo_minatar")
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
