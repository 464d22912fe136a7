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
losses, `make_train` (one jitted function: lax.scan over updates, inside it the rollout scan,
the target scan and epochs x minibatches scans, vmapped over seeds), logging and `main`.

    python purejaxql/pqn_playground.py env=CheetahRun
    python purejaxql/pqn_playground.py env=WalkerRun num_seeds=5
    python purejaxql/pqn_playground.py -m env=CheetahRun,HopperHop seed=0,1,2
"""

import csv
import json
import math
import os
import time
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config" / "playground"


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
    if alg["bootstrap"] not in ("greedy", "executed"):
        raise ConfigError(f"alg.bootstrap must be 'greedy' or 'executed', got {alg['bootstrap']!r}.")
    if alg["truncation"] not in ("bootstrap", "terminal"):
        raise ConfigError(
            f"alg.truncation must be 'bootstrap' or 'terminal', got {alg['truncation']!r}."
        )
    if not 0.0 < alg["sigma_decay_fraction"] <= 1.0:
        raise ConfigError("alg.sigma_decay_fraction must lie in (0, 1].")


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


def update_stats(stats: RunningStats, x: jax.Array) -> RunningStats:
    """Merge a batch (leading axes flattened) into the running moments (Chan et al.)."""
    x = x.reshape((-1,) + stats.mean.shape)
    n = x.shape[0]
    batch_mean, batch_var = x.mean(0), x.var(0)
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


class VecEnv:
    """Batched reset/step over `num_envs` copies of a Playground-style env (reset(rng) and
    step(state, action), states with .obs/.reward/.done/.data). Resets go to a cached start
    state per env, as Playground's own training wrapper does, or to a fresh one if full_reset."""

    def __init__(self, env, num_envs, episode_length, actor_key="state",
                 critic_key="privileged_state", randomizer=None, rng=None, full_reset=False):
        self.env, self.num_envs, self.episode_length = env, num_envs, episode_length
        self.keys, self.full_reset = (actor_key, critic_key), full_reset
        if randomizer is None:
            self._reset, self._step = jax.vmap(env.reset), jax.vmap(env.step)
        else:
            from mujoco_playground._src.wrapper import BraxDomainRandomizationVmapWrapper

            keys = jax.random.split(rng, num_envs)
            dr_env = BraxDomainRandomizationVmapWrapper(env, partial(randomizer, rng=keys))
            self._reset, self._step = dr_env.reset, dr_env.step

    def obs(self, state: EnvState) -> dict:
        return split_obs(state.inner.obs, *self.keys)

    def reset(self, rng) -> EnvState:
        rng, key = jax.random.split(rng)
        inner = self._reset(jax.random.split(key, self.num_envs))
        zeros = jnp.zeros(self.num_envs)
        return EnvState(inner, inner, zeros.astype(jnp.int32), zeros, rng)

    def step(self, state: EnvState, action) -> tuple[EnvState, Step]:
        nxt = self._step(state.inner, action)
        steps = state.steps + 1
        terminated = nxt.done.astype(bool)
        truncated = (steps >= self.episode_length) & ~terminated
        done = terminated | truncated
        ep_return = state.ep_return + nxt.reward
        rng = state.rng
        if self.full_reset:
            rng, key = jax.random.split(rng)
            restart = self._reset(jax.random.split(key, self.num_envs))
        else:  # like Playground: reset physics and observation, keep the env's info
            restart = state.first.replace(info=nxt.info, metrics=nxt.metrics)

        def where_done(a, b):
            if a.ndim == 0 or a.shape[0] != self.num_envs:  # e.g. MuJoCo Warp's shared buffers
                return b
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        inner = jax.tree.map(where_done, restart, nxt)
        new_state = EnvState(inner, state.first, jnp.where(done, 0, steps),
                             jnp.where(done, 0.0, ep_return), rng)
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


def make_train(config: dict, env=None, episode_length=None, log_fn: Callable | None = None):
    """Return `train(rng) -> (final TrainState per seed, metrics [chunks, seeds])`, jit-able.

    `env` (with `episode_length`) replaces the Playground task, for tests and custom tasks; it
    needs reset(rng)/step(state, action) on single envs and states with .obs/.reward/.done/.data
    like Playground's. `log_fn(chunk, metrics)` is called on the host after every chunk.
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
    train_env = VecEnv(env, num_envs, episode_length, *obs_keys, randomizer=randomizer,
                       rng=jax.random.PRNGKey(config["seed"]), full_reset=env_cfg["full_reset"])
    eval_env = VecEnv(env, alg["num_eval_envs"], episode_length, *obs_keys)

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

    def explore(rng, det_action, sigma):
        noise = sigma * action_scale * jax.random.normal(rng, det_action.shape)
        return jnp.clip(det_action + noise, low, high)

    def init(rng) -> TrainState:
        rng, k_actor, k_critic, k_env = jax.random.split(rng, 4)
        env_state = train_env.reset(k_env)
        obs = jax.tree.map(lambda x: x[0], train_env.obs(env_state))
        actor_params = actor.init(k_actor, obs["actor"])
        critic_params = critic.init(k_critic, critic_input(obs), jnp.zeros(action_dim))
        return TrainState(
            actor_params, critic_params, actor_tx.init(actor_params), critic_tx.init(critic_params),
            {k: init_stats(v.shape) for k, v in obs.items()}, init_stats(()),
            jnp.zeros(num_envs), env_state, jnp.asarray(0), rng,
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
        obs_stats = jax.tree.map(update_stats, ts.obs_stats, traj.obs,
                                 is_leaf=lambda x: isinstance(x, RunningStats))
        reward_stats = update_stats(ts.reward_stats, traj.disc_return)
        rewards, done = traj.reward, traj.terminated | traj.truncated
        if alg["normalize_reward"]:
            rewards = rewards / jnp.sqrt(reward_stats.var + 1e-8)

        # 3. Q(lambda) targets with the current critic, computed once per rollout.
        if alg["bootstrap"] == "greedy":  # V(s') = Q(s', pi(s'))
            boot_action = policy(ts.actor_params, obs_stats, traj.next_obs)
        else:  # V(s') = Q(s', a'): the action executed next, or a fresh exploration sample
            fresh = explore(k_boot, policy(ts.actor_params, obs_stats, traj.next_obs), sigma)
            boot_action = executed_next_actions(traj.action, fresh, done)
        next_values = q_value(ts.critic_params, obs_stats, traj.next_obs, boot_action)
        terminal = done if alg["truncation"] == "terminal" else traj.terminated
        targets = q_lambda_targets(rewards, next_values, terminal, done, gamma, lam)

        # 4. Several epochs of minibatch updates of critic, then actor.
        def minibatch_step(carry, mb):
            actor_params, critic_params, actor_opt, critic_opt = carry
            obs = norm_obs(obs_stats, mb["obs"])
            (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, argnums=1, has_aux=True)(
                critic, critic_params, critic_input(obs), mb["action"], mb["target"])
            upd, critic_opt = critic_tx.update(grads, critic_opt, critic_params)
            critic_params = optax.apply_updates(critic_params, upd)
            (a_loss, pen), grads = jax.value_and_grad(actor_loss, argnums=2, has_aux=True)(
                actor, critic, actor_params, critic_params, obs["actor"], critic_input(obs),
                mb["det_action"], alg["penalty_beta"], alg["penalty_tau"], action_scale)
            upd, actor_opt = actor_tx.update(grads, actor_opt, actor_params)
            actor_params = optax.apply_updates(actor_params, upd)
            return (actor_params, critic_params, actor_opt, critic_opt), (c_loss, a_loss, pen, q_mean)

        batch = {"obs": traj.obs, "action": traj.action, "det_action": traj.det_action,
                 "target": targets}
        batch = jax.tree.map(lambda x: x.reshape((sizes["batch"],) + x.shape[2:]), batch)

        def epoch(carry, rng):
            perm = jax.random.permutation(rng, sizes["batch"])
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((alg["num_minibatches"], -1) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, mbs)

        carry = (ts.actor_params, ts.critic_params, ts.actor_opt, ts.critic_opt)
        carry, (c_loss, a_loss, pen, q_mean) = jax.lax.scan(
            epoch, carry, jax.random.split(k_perm, alg["num_epochs"]))

        metrics = dict(critic_loss=c_loss.mean(), actor_loss=a_loss.mean(), penalty=pen.mean(),
                       q_mean=q_mean.mean(), target_mean=targets.mean(), sigma=sigma,
                       episodes=done.sum(), return_sum=traj.episode_return.sum())
        ts = TrainState(*carry, obs_stats, reward_stats, disc_return, env_state, ts.update + 1, rng)
        return ts, metrics

    def evaluate(ts: TrainState, rng):
        """Mean undiscounted return of one episode of the deterministic policy per eval env."""

        def step(carry, _):
            env_state, ret, alive = carry
            action = policy(ts.actor_params, ts.obs_stats, eval_env.obs(env_state))
            env_state, out = eval_env.step(env_state, action)
            ret = ret + alive * out.reward
            alive = alive * ~(out.terminated | out.truncated)
            return (env_state, ret, alive), None

        carry = (eval_env.reset(rng), jnp.zeros(alg["num_eval_envs"]), jnp.ones(alg["num_eval_envs"]))
        (_, ret, _), _ = jax.lax.scan(step, carry, None, episode_length)
        return ret.mean()

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def run_chunk(ts: TrainState):
        ts, m = jax.lax.scan(update_step, ts, None, sizes["updates_per_chunk"])
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        metrics = {k: m[k].mean() for k in ("critic_loss", "actor_loss", "penalty", "q_mean",
                                            "target_mean")}
        metrics.update(
            eval_return=evaluate(ts, k_eval),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(), sigma=m["sigma"][-1],
            lr=lr(ts.update * alg["num_epochs"] * alg["num_minibatches"]),
            finite_critic_loss=jnp.isfinite(m["critic_loss"]).all(),
            finite_actor_loss=jnp.isfinite(m["actor_loss"]).all(),
            finite_critic_params=finite(ts.critic_params),
            finite_actor_params=finite(ts.actor_params),
        )
        return ts, metrics

    def train(rng):
        ts = jax.vmap(init)(jax.random.split(rng, config["num_seeds"]))

        def chunk(ts, i):
            ts, metrics = jax.vmap(run_chunk)(ts)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return ts, metrics

        return jax.lax.scan(chunk, ts, jnp.arange(sizes["num_chunks"]))

    return train


# ----------------------------------------------------------------------------------------------
# Logging, run directory, main
# ----------------------------------------------------------------------------------------------

METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "train_episodes", "critic_loss", "actor_loss", "penalty", "q_mean", "target_mean",
                 "sigma", "lr"]
FINITE_CHECKS = [("finite_critic_loss", "critic loss"), ("finite_actor_loss", "actor loss"),
                 ("finite_critic_params", "critic parameters"),
                 ("finite_actor_params", "actor parameters")]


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


def flat_arrays(tree, prefix: str) -> dict:
    from flax.traverse_util import flatten_dict

    flat = flatten_dict(jax.tree.map(np.asarray, tree), sep="/")
    return {f"{prefix}/{k}": np.ascontiguousarray(v) for k, v in flat.items()}


def save_final(ts: TrainState, config: dict, run_dir: Path) -> list[Path]:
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
        save_file(tensors, str(path))
        paths.append(path)
    return paths


def run(config: dict, run_dir: Path) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, params and summary.json."""
    import yaml

    run_dir.mkdir(parents=True, exist_ok=True)
    validate(config)
    if jax.default_backend() == "cpu":
        print("No GPU found: JAX runs on the CPU, where MJX steps only a few hundred envs/s; "
              "expect full-size runs to take days (running anyway).")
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
                               name=f"pqn_{config['env']['name']}_s{config['seed']}")
    sizes = schedule_sizes(config)
    logger = RunLogger(config, sizes, run_dir, wandb_run)
    train = make_train(config, log_fn=logger)
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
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
    summary = dict(env=config["env"]["name"], seeds=[r["seed"] for r in last],
                   final_eval_return=finals.tolist(), final_eval_mean=float(finals.mean()),
                   final_eval_std=float(finals.std()), env_steps=sizes["num_updates"] * sizes["batch"],
                   train_seconds=wall, compile_seconds=logger.t0 - t,
                   steps_per_second=sizes["num_updates"] * sizes["batch"] * config["num_seeds"] / wall,
                   device=str(jax.devices()[0].device_kind), backend=jax.default_backend())
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"Final eval return {summary['final_eval_mean']:.1f} ± {summary['final_eval_std']:.1f} "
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

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="pqn_playground")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        config = config_from_hydra(cfg)
        try:
            validate(config)
            check_env_name(config["env"]["name"], playground_domains())
            run(config, Path(HydraConfig.get().runtime.output_dir))
        except ConfigError as e:
            raise SystemExit(str(e)) from None

    main()
