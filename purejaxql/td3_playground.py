"""TD3 for continuous control on MuJoCo Playground (MJX), following FastTD3's recipe.

FastTD3 (Seo et al., 2025, arXiv 2505.22642, github.com/younggyoseo/FastTD3) is TD3 (Fujimoto et
al., 2018) scaled to massively parallel simulation: a thousand envs feed a large replay buffer,
every vector env step is followed by a few large-batch gradient steps, n-step returns, clipped
double Q, target policy smoothing, delayed actor updates, a per-env Gaussian exploration scale,
observation normalisation and AdamW. This script is that recipe without FastTD3's distributional
(C51) critic: the two critics are scalar and regressed with a squared error.

  explore   a = clip(pi(s) + sigma_e * N(0, 1)),  sigma_e ~ U(std_min, std_max) per env, redrawn
            whenever that env's episode ends
  store     (s, a, r, terminated, truncated, s'_true) in a replay buffer with one time line per env
  target    y = sum_{j<=m} gamma^j r_j + gamma^(m+1) (1 - term_m) min_k Q'_k(s'_m, a'),
            a' = clip(pi(s'_m) + clip(sigma_p * N(0, 1), -c, c)), m = the first episode end
            within the n sampled steps (n - 1 if none): the n-step return stops at episode ends
  critic    sum_k mean (Q_k(s_0, a_0) - y)^2, num_updates times per vector env step; the target
            critics Q' follow by Polyak averaging with rate tau after every gradient step
  actor     -min_k Q_k(s, pi(s)) on every policy_frequency-th gradient step

The file reads top to bottom: validation, networks, running normaliser, the environment wrapper
(auto-reset that keeps the true final observation), TD3 targets and losses, `make_train` (one
jitted function: lax.scan over evaluation chunks, vmap over seeds, lax.scan over vector env
steps, each followed by a lax.scan over gradient steps), logging and `main`. Like the other
scripts it imports nothing from them: environment wrapper, normaliser and run-directory writer
are copies of pqn_playground.py's.

    python purejaxql/td3_playground.py env=CheetahRun
    python purejaxql/td3_playground.py env=WalkerRun num_seeds=2 alg.total_timesteps=2e7
"""

import csv
import json
import time
from functools import partial
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import flashbax as fbx
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from omegaconf import OmegaConf

ALGORITHM = "td3_playground"  # the name under which purejaxql.compare groups these runs
ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "config" / "playground_td3"  # td3_playground.yaml and the TD3 presets alg/*.yaml
# The task files env/<Task>.yaml are pqn_playground's: td3_playground.yaml puts their folder on
# Hydra's search path as file://${purejaxql_root:}/config/playground (this resolver gives the
# repository root, so any working directory will do), and the `/alg: <domain>` each task file
# selects then resolves to this script's presets in CONFIG_DIR/alg, searched first.
ENV_CONFIG_DIR = ROOT / "config" / "playground"


if not OmegaConf.has_resolver("purejaxql_root"):
    OmegaConf.register_new_resolver("purejaxql_root", lambda: str(ROOT))


class ConfigError(ValueError):
    """A bad setting, reported in one sentence before anything is compiled."""


# ----------------------------------------------------------------------------------------------
# Environments and validation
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


def first_update(alg: dict) -> int:
    """Vector env steps collected before the first gradient step: alg.learning_starts, and at
    least alg.n_steps so that an n-step sequence can be sampled."""
    return max(int(alg["learning_starts"]), int(alg["n_steps"]))


def validate(config: dict) -> None:
    """Fail fast, in one sentence per problem, on settings that cannot train."""
    alg = config["alg"]
    for key in ("num_envs", "batch_size", "buffer_size", "num_updates", "policy_frequency",
                "n_steps", "num_critics", "num_eval_envs", "total_timesteps"):
        if not (isinstance(alg[key], (int, float)) and alg[key] > 0):
            raise ConfigError(f"alg.{key} must be a positive number, got {alg[key]!r}.")
    for key in ("num_seeds", "num_evals"):
        if not (isinstance(config[key], int) and config[key] > 0):
            raise ConfigError(f"{key} must be a positive integer, got {config[key]!r}.")
    if not (isinstance(alg["learning_starts"], int) and alg["learning_starts"] >= 0):
        raise ConfigError(
            f"alg.learning_starts must be a non-negative integer, got {alg['learning_starts']!r}."
        )
    if alg["n_steps"] > alg["buffer_size"]:
        raise ConfigError(
            f"alg.n_steps = {alg['n_steps']} is longer than the replay buffer's per-env length "
            f"alg.buffer_size = {alg['buffer_size']}; lower alg.n_steps or raise alg.buffer_size."
        )
    if alg["total_timesteps"] < alg["num_envs"]:
        raise ConfigError(
            f"alg.total_timesteps = {alg['total_timesteps']:.0f} is smaller than one step of all "
            f"alg.num_envs = {alg['num_envs']} envs; raise it or use fewer envs."
        )
    start = first_update(alg)
    if schedule_sizes(config)["num_updates"] < start:
        raise ConfigError(
            f"alg.total_timesteps = {alg['total_timesteps']:.0f} ends before the first gradient "
            f"step, which comes after max(alg.learning_starts, alg.n_steps) = {start} steps of "
            f"all {alg['num_envs']} envs; raise it or lower alg.learning_starts."
        )
    if alg["truncation"] not in ("bootstrap", "terminal"):
        raise ConfigError(
            f"alg.truncation must be 'bootstrap' or 'terminal', got {alg['truncation']!r}."
        )
    if alg["compute_dtype"] not in ("bfloat16", "float32"):
        raise ConfigError(
            f"alg.compute_dtype must be 'bfloat16' or 'float32', got {alg['compute_dtype']!r}."
        )
    if not 0.0 < alg["tau"] <= 1.0:
        raise ConfigError(f"alg.tau must lie in (0, 1], got {alg['tau']!r}.")
    if not 0.0 < alg["gamma"] <= 1.0:
        raise ConfigError(f"alg.gamma must lie in (0, 1], got {alg['gamma']!r}.")
    if not 0.0 <= alg["std_min"] <= alg["std_max"]:
        raise ConfigError(
            f"alg.std_min and alg.std_max must satisfy 0 <= std_min <= std_max, got "
            f"{alg['std_min']!r} and {alg['std_max']!r}."
        )
    for key in ("policy_noise", "noise_clip", "weight_decay", "max_grad_norm"):
        if alg[key] < 0:
            raise ConfigError(f"alg.{key} must be non-negative, got {alg[key]!r}.")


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
# Networks: Dense -> (LayerNorm) -> ReLU per hidden layer
# ----------------------------------------------------------------------------------------------


def dense(features: int, dtype: str, **kwargs) -> nn.Dense:
    """A Dense layer computing in `dtype` (alg.compute_dtype), its parameters kept in float32.
    bfloat16 is FastTD3's mixed precision (autocast to bf16): bf16 operands on the GPU's tensor
    cores, at the default precision whatever the global one (which stays at the config's
    matmul_precision for the physics). The hidden layers use it; the output layers stay float32
    (a bf16 Q-value of 33 would be rounded to a multiple of 0.25), which costs next to nothing."""
    if dtype == "float32":
        return nn.Dense(features, **kwargs)
    return nn.Dense(features, dtype=jnp.dtype(dtype), precision=jax.lax.Precision.DEFAULT, **kwargs)


class MLP(nn.Module):
    hidden: Sequence[int]
    layer_norm: bool = True
    dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = dense(width, self.dtype)(x)
            if self.layer_norm:  # in float32, as under autocast
                x = nn.LayerNorm(dtype=jnp.float32)(x)
            x = nn.relu(x)
        return x


class Actor(nn.Module):
    """Deterministic policy; tanh output scaled to the action bounds [low, high]. The output layer
    starts near zero (weights ~ N(0, init_scale^2), FastTD3's init), so early actions are mostly
    exploration noise."""

    hidden: Sequence[int]
    action_dim: int
    layer_norm: bool = True
    init_scale: float = 0.01
    low: float = -1.0
    high: float = 1.0
    dtype: str = "float32"

    @nn.compact
    def __call__(self, obs):
        x = MLP(self.hidden, self.layer_norm, self.dtype)(obs)
        x = nn.Dense(self.action_dim, kernel_init=nn.initializers.normal(self.init_scale),
                     bias_init=nn.initializers.zeros)(x.astype(jnp.float32))
        return self.low + (jnp.tanh(x) + 1.0) * 0.5 * (self.high - self.low)


class Critic(nn.Module):
    """Q(s, a) with the action concatenated at the input."""

    hidden: Sequence[int]
    layer_norm: bool = True
    dtype: str = "float32"

    @nn.compact
    def __call__(self, obs, action):
        x = MLP(self.hidden, self.layer_norm, self.dtype)(jnp.concatenate([obs, action], axis=-1))
        return nn.Dense(1)(x.astype(jnp.float32))[..., 0]


class CriticEnsemble(nn.Module):
    """K independent critics (TD3's twin critics for K = 2), stacked on a leading axis."""

    hidden: Sequence[int]
    num_critics: int
    layer_norm: bool = True
    dtype: str = "float32"

    @nn.compact
    def __call__(self, obs, action):
        ensemble = nn.vmap(
            Critic, variable_axes={"params": 0}, split_rngs={"params": True},
            in_axes=None, out_axes=0, axis_size=self.num_critics,
        )
        return ensemble(self.hidden, self.layer_norm, self.dtype)(obs, action)


# ----------------------------------------------------------------------------------------------
# Running mean / variance (observation normalisation)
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
    With a domain `randomizer`, every env has its own randomised model, drawn from the key given
    to reset and kept in the EnvState (model_keys)."""

    def __init__(self, env, num_envs, episode_length, actor_key="state",
                 critic_key="privileged_state", randomizer=None, full_reset=False):
        self.env, self.num_envs, self.episode_length = env, num_envs, episode_length
        self.keys, self.full_reset = (actor_key, critic_key), full_reset
        self.randomizer = randomizer

    def _vmapped(self, model_keys):
        """Batched reset and step; with a randomiser, over the envs' randomised models."""
        if self.randomizer is None:
            return jax.vmap(self.env.reset), jax.vmap(self.env.step)
        from mujoco_playground._src.wrapper import BraxDomainRandomizationVmapWrapper

        dr_env = BraxDomainRandomizationVmapWrapper(self.env, partial(self.randomizer, rng=model_keys))
        return dr_env.reset, dr_env.step

    def _reset(self, keys, model_keys):
        return self._vmapped(model_keys)[0](keys)

    def obs(self, state: EnvState) -> dict:
        return split_obs(state.inner.obs, *self.keys)

    def reset(self, rng, model_rng=None) -> EnvState:
        """Start every env; `model_rng` (needed with a randomiser) draws the envs' models."""
        if (self.randomizer is None) != (model_rng is None):
            raise ValueError("VecEnv.reset takes model_rng exactly when the env has a randomizer")
        model_keys = None if model_rng is None else jax.random.split(model_rng, self.num_envs)
        rng, key = jax.random.split(rng)
        inner = self._reset(jax.random.split(key, self.num_envs), model_keys)
        zeros = jnp.zeros(self.num_envs)
        return EnvState(inner, inner, zeros.astype(jnp.int32), zeros, rng, model_keys)

    def step(self, state: EnvState, action) -> tuple[EnvState, Step]:
        nxt = self._vmapped(state.model_keys)[1](state.inner, action)
        steps = state.steps + 1
        terminated = nxt.done.astype(bool)
        truncated = (steps >= self.episode_length) & ~terminated
        done = terminated | truncated
        ep_return = state.ep_return + nxt.reward
        rng = state.rng
        if self.full_reset:
            rng, key = jax.random.split(rng)
            restart = self._reset(jax.random.split(key, self.num_envs), state.model_keys)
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
# Replay buffer, n-step transitions, TD3 targets, losses
# ----------------------------------------------------------------------------------------------
# The replay buffer is flashbax's trajectory buffer: one time line per env (FastTD3's layout,
# alg.buffer_size steps each), sampled as uniformly drawn length-n sequences that never cross the
# write position; an n-step transition is then read off each sequence by `nstep_transition`.


class Transition(NamedTuple):
    obs: dict  # s_t per stream ('actor', and 'critic' for dict observations)
    action: jax.Array  # executed (noisy, clipped) action
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    next_obs: dict  # true s_{t+1} (the final observation where the episode ended)


def make_buffer(num_envs: int, buffer_size: int, batch_size: int, n_steps: int):
    return fbx.make_trajectory_buffer(
        add_batch_size=num_envs, sample_batch_size=batch_size, sample_sequence_length=n_steps,
        period=1, min_length_time_axis=n_steps, max_length_time_axis=buffer_size,
    )


def nstep_transition(seq: Transition, gamma: float, truncation: str = "bootstrap"):
    """One n-step transition per sampled sequence (fields [B, n, ...], consecutive steps of one
    env). The return runs up to and including the first step where an episode ended (or all n
    steps): m = that step's index,

        R = sum_{j<=m} gamma^j r_j,   discount = gamma^(m+1),   bootstrap from next_obs_m,

    terminal = terminated_m (or terminated_m | truncated_m with truncation='terminal'), so a
    time-limit end bootstraps from the true final observation. Returns (obs_0, action_0, R,
    discount, terminal, next_obs_m)."""
    ended = seq.terminated | seq.truncated
    n = ended.shape[1]
    ends_before = jnp.cumsum(ended, axis=1) - ended  # episode ends strictly before step j
    include = ends_before == 0
    last = include.sum(1) - 1  # m
    reward = jnp.sum(jnp.where(include, seq.reward * gamma ** jnp.arange(n), 0.0), axis=1)
    rows = jnp.arange(ended.shape[0])
    terminal = (ended if truncation == "terminal" else seq.terminated)[rows, last]
    next_obs = jax.tree.map(lambda x: x[rows, last], seq.next_obs)
    first = jax.tree.map(lambda x: x[:, 0], (seq.obs, seq.action))
    return first[0], first[1], reward, gamma ** (last + 1.0), terminal, next_obs


def smoothed_action(det_action, noise, policy_noise, noise_clip, low, high, scale=1.0):
    """TD3's target policy smoothing: clip(pi(s') + clip(sigma_p * eps, -c, c), low, high), with
    eps ~ N(0, 1) given as `noise` (sigma_p and c in units of the half action range `scale`)."""
    eps = jnp.clip(policy_noise * noise, -noise_clip, noise_clip) * scale
    return jnp.clip(det_action + eps, low, high)


def ensemble_value(q, clipped_double_q: bool):
    """[K, B] critic values -> [B]: the minimum (clipped double Q) or the mean."""
    return q.min(0) if clipped_double_q else q.mean(0)


def td3_targets(seq: Transition, noise, target_policy: Callable, target_q: Callable, gamma,
                policy_noise, noise_clip, low, high, scale=1.0, clipped_double_q=True,
                truncation="bootstrap"):
    """TD3 targets y = R + discount * (1 - terminal) * min_k Q'_k(s'_m, smoothed pi(s'_m)) for
    sampled sequences; `target_policy(next_obs)` and `target_q(next_obs, action) -> [K, B]` are
    the (target) actor and target critics. Also returns the n-step transition's (obs, action)."""
    obs, action, reward, discount, terminal, next_obs = nstep_transition(seq, gamma, truncation)
    next_action = smoothed_action(target_policy(next_obs), noise, policy_noise, noise_clip,
                                  low, high, scale)
    next_value = ensemble_value(target_q(next_obs, next_action), clipped_double_q)
    return obs, action, reward + discount * (1.0 - terminal) * next_value


def polyak(target, online, tau: float):
    """target <- (1 - tau) * target + tau * online, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def delayed_polyak(target, online, tau: float, now):
    """polyak(target, online, tau) where `now` is true, else target unchanged."""
    return jax.tree.map(lambda t, p: jnp.where(now, p, t), target, polyak(target, online, tau))


def critic_loss(critic, params, critic_obs, action, target):
    """Squared error of every critic to the same targets, averaged over the batch and summed
    over critics (FastTD3 sums its two critics' losses)."""
    q = critic.apply(params, critic_obs, action)  # [K, B]
    return ((q - target) ** 2).mean(-1).sum(), q.mean()


def actor_loss(actor, critic, params, critic_params, actor_obs, critic_obs, clipped_double_q):
    """-Q(s, pi(s)) with Q the minimum of the critics (FastTD3) or their mean."""
    q = critic.apply(critic_params, critic_obs, actor.apply(params, actor_obs))
    return -ensemble_value(q, clipped_double_q).mean()


def draw_noise_scales(rng, num_envs: int, std_min: float, std_max: float):
    """FastTD3's exploration: one noise std per env, uniform in [std_min, std_max]."""
    return jax.random.uniform(rng, (num_envs, 1), minval=std_min, maxval=std_max)


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


class TrainState(NamedTuple):
    actor_params: Any
    critic_params: Any
    target_actor_params: Any  # a copy of actor_params unless alg.target_actor (then Polyak)
    target_critic_params: Any
    actor_opt: Any
    critic_opt: Any
    obs_stats: dict  # RunningStats per observation stream ('actor', and 'critic' if separate)
    buffer: Any  # flashbax trajectory-buffer state
    noise_scale: jax.Array  # [num_envs, 1] exploration std per env
    env_state: EnvState
    rng: jax.Array


def schedule_sizes(config: dict) -> dict:
    """Iterations (one vector env step of all envs, then alg.num_updates gradient steps),
    evaluation chunks and gradient-step counts implied by the config. `batch` is the env steps
    per iteration and `num_updates` the number of iterations (the `update` column of
    metrics.csv), named as in pqn_playground so the two scripts' metrics read alike."""
    alg = config["alg"]
    batch = int(alg["num_envs"])
    iterations = int(alg["total_timesteps"]) // batch
    num_chunks = max(1, min(config["num_evals"], iterations))
    per_chunk = iterations // num_chunks
    num_iters = num_chunks * per_chunk
    learning_iters = max(0, num_iters - first_update(alg) + 1)
    critic_steps = learning_iters * int(alg["num_updates"])
    return dict(batch=batch, num_chunks=num_chunks, updates_per_chunk=per_chunk,
                num_updates=num_iters, critic_steps=critic_steps,
                actor_steps=critic_steps // int(alg["policy_frequency"]))


def seed_keys(seed, num_seeds: int):
    """One PRNG key per vmapped seed. Seed i of a `num_seeds` run is labelled `seed + i` in the
    metrics and trains from PRNGKey(seed + i), exactly as the single run `seed=seed+i` does."""
    if jnp.ndim(seed) != 0 or not jnp.issubdtype(jnp.result_type(seed), jnp.integer):
        # a PRNG key (as purejaxrl's train takes) would broadcast into extra seeds unnoticed
        raise TypeError(f"train(seed) takes one integer seed, e.g. train(0), but got a "
                        f"{jnp.result_type(seed)}{list(jnp.shape(seed))} value (the PRNG keys are "
                        f"made inside, one per seed).")
    return jax.vmap(jax.random.PRNGKey)(seed + jnp.arange(num_seeds))


def make_train(config: dict, env=None, episode_length=None, log_fn: Callable | None = None):
    """Return `train(seed) -> (final TrainState per seed, metrics [chunks, seeds])`, jit-able.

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
    num_envs, num_updates, pf = alg["num_envs"], alg["num_updates"], alg["policy_frequency"]
    start = first_update(alg)
    obs_keys = (env_cfg["actor_obs_key"], env_cfg["critic_obs_key"])
    low, high = float(alg["action_low"]), float(alg["action_high"])
    action_scale = (high - low) / 2.0
    action_dim = env.action_size
    train_env = VecEnv(env, num_envs, episode_length, *obs_keys, randomizer=randomizer,
                       full_reset=env_cfg["full_reset"])
    eval_env = VecEnv(env, alg["num_eval_envs"], episode_length, *obs_keys)
    buffer = make_buffer(num_envs, alg["buffer_size"], alg["batch_size"], alg["n_steps"])

    actor = Actor(tuple(alg["actor_hidden"]), action_dim, alg["layer_norm"], alg["init_scale"],
                  low, high, alg["compute_dtype"])
    critic = CriticEnsemble(tuple(alg["critic_hidden"]), alg["num_critics"], alg["layer_norm"],
                            alg["compute_dtype"])

    def optimiser(lr, lr_end, steps):
        # AdamW with FastTD3's cosine schedule from lr to lr_end (constant when they are equal)
        schedule = optax.cosine_decay_schedule(lr, max(steps, 1), alpha=lr_end / lr)
        adamw = optax.adamw(schedule, weight_decay=alg["weight_decay"])
        if alg["max_grad_norm"] > 0:
            return optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), adamw), schedule
        return adamw, schedule

    actor_tx, _ = optimiser(alg["actor_lr"], alg["actor_lr_end"], sizes["actor_steps"])
    critic_tx, critic_lr = optimiser(alg["critic_lr"], alg["critic_lr_end"], sizes["critic_steps"])
    gamma, clipped = alg["gamma"], alg["clipped_double_q"]

    def norm_obs(stats, obs):
        if not alg["normalize_obs"]:
            return obs
        return {k: normalize(stats[k], v) for k, v in obs.items()}

    def policy(params, stats, obs):
        return actor.apply(params, norm_obs(stats, obs)["actor"])

    def init(seed_key) -> TrainState:
        rng, k_actor, k_critic, k_env, k_noise = jax.random.split(seed_key, 5)
        env_state = train_env.reset(k_env, None if randomizer is None else randomizer_key(seed_key))
        obs = jax.tree.map(lambda x: x[0], train_env.obs(env_state))
        actor_params = actor.init(k_actor, obs["actor"])
        critic_params = critic.init(k_critic, critic_input(obs), jnp.zeros(action_dim))
        example = Transition(obs, jnp.zeros(action_dim), jnp.zeros(()), jnp.zeros((), bool),
                             jnp.zeros((), bool), obs)
        return TrainState(
            actor_params, critic_params, actor_params, critic_params,
            actor_tx.init(actor_params), critic_tx.init(critic_params),
            {k: init_stats(v.shape) for k, v in obs.items()}, buffer.init(example),
            draw_noise_scales(k_noise, num_envs, alg["std_min"], alg["std_max"]), env_state, rng,
        )

    def gradient_step(ts: TrainState, replay, key, step):
        """One critic update on a fresh batch, the delayed actor update, the Polyak averaging.
        `ts` comes without its buffer (`replay`, read only), which then stays out of the carry."""
        k_sample, k_smooth = jax.random.split(key)
        seq = buffer.sample(replay, k_sample).experience
        noise = jax.random.normal(k_smooth, (alg["batch_size"], action_dim))
        stats = ts.obs_stats
        obs, action, target = td3_targets(
            seq, noise, lambda o: policy(ts.target_actor_params, stats, o),
            lambda o, a: critic.apply(ts.target_critic_params, critic_input(norm_obs(stats, o)), a),
            gamma, alg["policy_noise"], alg["noise_clip"], low, high, action_scale, clipped,
            alg["truncation"])
        obs = norm_obs(stats, obs)
        (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, argnums=1, has_aux=True)(
            critic, ts.critic_params, critic_input(obs), action, target)
        upd, critic_opt = critic_tx.update(grads, ts.critic_opt, ts.critic_params)
        critic_params = optax.apply_updates(ts.critic_params, upd)

        def update_actor(_):
            a_loss, grads = jax.value_and_grad(actor_loss, argnums=2)(
                actor, critic, ts.actor_params, critic_params, obs["actor"], critic_input(obs),
                clipped)
            upd, actor_opt = actor_tx.update(grads, ts.actor_opt, ts.actor_params)
            return optax.apply_updates(ts.actor_params, upd), actor_opt, a_loss

        def keep_actor(_):
            return ts.actor_params, ts.actor_opt, jnp.zeros(())

        actor_now = (step + 1) % pf == 0  # same for all seeds: a real branch, not a select
        actor_params, actor_opt, a_loss = jax.lax.cond(actor_now, update_actor, keep_actor, None)
        # TD3's target actor moves only when the actor does (the delayed policy update)
        target_actor = (delayed_polyak(ts.target_actor_params, actor_params, alg["tau"], actor_now)
                        if alg["target_actor"] else actor_params)
        ts = ts._replace(actor_params=actor_params, critic_params=critic_params,
                         target_actor_params=target_actor,
                         target_critic_params=polyak(ts.target_critic_params, critic_params,
                                                     alg["tau"]),
                         actor_opt=actor_opt, critic_opt=critic_opt)
        return ts, dict(critic_loss=c_loss, q_mean=q_mean, target_mean=target.mean(),
                        actor_loss=a_loss, actor_updated=actor_now)

    def iteration(ts: TrainState, it):
        """One step of all envs with exploration noise into the buffer, then (once the buffer
        holds `start` steps per env) alg.num_updates gradient steps. `it` is the same for every
        seed (not vmapped), so the learning-start and delayed-actor branches are real branches."""
        rng, k_act, k_noise, k_learn = jax.random.split(ts.rng, 4)
        obs = train_env.obs(ts.env_state)
        det_action = policy(ts.actor_params, ts.obs_stats, obs)
        noise = ts.noise_scale * action_scale * jax.random.normal(k_act, det_action.shape)
        action = jnp.clip(det_action + noise, low, high)
        env_state, out = train_env.step(ts.env_state, action)
        transition = Transition(obs, action, out.reward, out.terminated, out.truncated,
                                out.next_obs)
        done = out.terminated | out.truncated
        fresh = draw_noise_scales(k_noise, num_envs, alg["std_min"], alg["std_max"])
        ts = ts._replace(
            buffer=buffer.add(ts.buffer, jax.tree.map(lambda x: x[:, None], transition)),
            obs_stats=jax.tree.map(update_stats, ts.obs_stats, obs,
                                   is_leaf=lambda x: isinstance(x, RunningStats)),
            noise_scale=jnp.where(done[:, None], fresh, ts.noise_scale),
            env_state=env_state, rng=rng)

        def learn(ts):
            steps = it * num_updates + jnp.arange(num_updates)
            return jax.lax.scan(lambda t, x: gradient_step(t, replay, *x), ts,
                                (jax.random.split(k_learn, num_updates), steps))

        def wait(ts):
            zeros = jnp.zeros(num_updates)
            return ts, dict(critic_loss=zeros, q_mean=zeros, target_mean=zeros, actor_loss=zeros,
                            actor_updated=jnp.zeros(num_updates, bool))

        replay = ts.buffer
        ts, m = jax.lax.cond(it + 1 >= start, learn, wait, ts._replace(buffer=None))
        ts = ts._replace(buffer=replay)
        learned = jnp.broadcast_to(it + 1 >= start, (num_updates,))
        metrics = dict(learned=learned, episodes=done.sum(), return_sum=out.episode_return.sum(),
                       sigma=ts.noise_scale.mean(), **m)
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

    def masked_mean(x, mask):  # NaN where nothing was computed (e.g. before learning starts)
        n = mask.sum()
        return jnp.where(n > 0, jnp.where(mask, x, 0.0).sum() / jnp.maximum(n, 1), jnp.nan)

    def run_chunk(ts: TrainState, chunk):
        its = chunk * sizes["updates_per_chunk"] + jnp.arange(sizes["updates_per_chunk"])
        ts, m = jax.lax.scan(iteration, ts, its)
        rng, k_eval = jax.random.split(ts.rng)
        ts = ts._replace(rng=rng)
        learned, actor_updated = m["learned"], m["actor_updated"]
        done_iters = (chunk + 1) * sizes["updates_per_chunk"]
        metrics = {k: masked_mean(m[k], learned) for k in ("critic_loss", "q_mean", "target_mean")}
        metrics.update(
            actor_loss=masked_mean(m["actor_loss"], actor_updated),
            penalty=jnp.zeros(()),  # pqn_playground's actor penalty; TD3 has none
            eval_return=evaluate(ts, k_eval),
            train_return=m["return_sum"].sum() / m["episodes"].sum(),  # NaN if none ended
            train_episodes=m["episodes"].sum(), sigma=m["sigma"][-1],
            lr=critic_lr(jnp.maximum(0, done_iters - start + 1) * num_updates),
            finite_critic_loss=jnp.isfinite(jnp.where(learned, m["critic_loss"], 0.0)).all(),
            finite_actor_loss=jnp.isfinite(jnp.where(actor_updated, m["actor_loss"], 0.0)).all(),
            finite_critic_params=finite(ts.critic_params),
            finite_actor_params=finite(ts.actor_params),
        )
        return ts, metrics

    def init_all(seed) -> TrainState:  # the initial TrainState of every seed
        return jax.vmap(init)(seed_keys(seed, config["num_seeds"]))

    def train(seed):
        def chunk(ts, i):
            ts, metrics = jax.vmap(run_chunk, in_axes=(0, None))(ts, i)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return ts, metrics

        # the config's precision wherever train is traced (main also sets it globally)
        with jax.default_matmul_precision(config["matmul_precision"]):
            return jax.lax.scan(chunk, init_all(seed), jnp.arange(sizes["num_chunks"]))

    train.init = init_all  # for tests: what train starts from
    return train


# ----------------------------------------------------------------------------------------------
# Logging, run directory, main (the same files and metrics.csv columns as pqn_playground.py)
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
                    f"{self.path or 'memory'}. Try a lower alg.critic_lr or alg.max_grad_norm=1."
                )


def flat_arrays(tree, prefix: str) -> dict:
    from flax.traverse_util import flatten_dict

    flat = flatten_dict(jax.tree.map(np.asarray, tree), sep="/")
    return {f"{prefix}/{k}": np.ascontiguousarray(v) for k, v in flat.items()}


def save_final(ts: TrainState, config: dict, run_dir: Path) -> list[Path]:
    """Actor, critic and target-critic parameters and the observation normaliser statistics,
    one safetensors file per seed (the replay buffer is not saved)."""
    from flax.core import unfreeze
    from safetensors.numpy import save_file

    paths = []
    for i in range(config["num_seeds"]):
        seed_i = partial(jax.tree.map, lambda x: x[i])
        tensors = {**flat_arrays(unfreeze(seed_i(ts.actor_params)), "actor"),
                   **flat_arrays(unfreeze(seed_i(ts.critic_params)), "critic"),
                   **flat_arrays(unfreeze(seed_i(ts.target_critic_params)), "target_critic")}
        for stream, stats in ts.obs_stats.items():
            tensors.update(flat_arrays(seed_i(stats._asdict()), f"obs_norm/{stream}"))
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path))
        paths.append(path)
    return paths


def plot_run(run_dir: Path) -> Path:
    """learning_curve.png (as pqn_playground writes it): eval return vs env steps and vs
    wall-clock, each seed and the mean."""
    import yaml
    from matplotlib.figure import Figure

    run_dir = Path(run_dir)
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    seeds = sorted({r["seed"] for r in rows})
    updates = sorted({r["update"] for r in rows})
    table = {(r["seed"], r["update"]): r for r in rows}
    fig = Figure(figsize=(11, 4), layout="constrained")
    for ax, x_key, label in zip(fig.subplots(1, 2), ("env_steps", "wall_time"),
                                ("env steps (per seed)", "wall-clock seconds")):
        for seed in seeds:
            mine = [table[(seed, u)] for u in updates if (seed, u) in table]
            ax.plot([r[x_key] for r in mine], [r["eval_return"] for r in mine], lw=0.8,
                    alpha=0.5, label=f"seed {seed:.0f}")
        full = [u for u in updates if all((s, u) in table for s in seeds)]
        ax.plot([table[(seeds[0], u)][x_key] for u in full],
                [np.mean([table[(s, u)]["eval_return"] for s in seeds]) for u in full],
                color="black", lw=2, label="mean")
        ax.set(xlabel=label, ylabel="eval return")
        ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    task = (yaml.safe_load((run_dir / "config.yaml").read_text())["env"])["name"]
    fig.suptitle(f"{task}: TD3, deterministic policy, {len(seeds)} seed(s)")
    path = run_dir / "learning_curve.png"
    fig.savefig(path, dpi=110)
    return path


def run(config: dict, run_dir: Path) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, params and summary.json."""
    import yaml

    run_dir.mkdir(parents=True, exist_ok=True)
    validate(config)
    config = {**config, "algorithm": ALGORITHM}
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
                               name=f"td3_{config['env']['name']}_s{config['seed']}")
    sizes = schedule_sizes(config)
    logger = RunLogger(config, sizes, run_dir, wandb_run)
    train = make_train(config, log_fn=logger)
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    print(f"Compiling ({sizes['num_updates']} iterations of {sizes['batch']} env steps and "
          f"{config['alg']['num_updates']} gradient steps, {config['num_seeds']} seed(s), "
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
    summary = dict(env=config["env"]["name"], algorithm=ALGORITHM, seeds=[r["seed"] for r in last],
                   final_eval_return=finals.tolist(), final_eval_mean=float(finals.mean()),
                   final_eval_std=float(finals.std()), env_steps=sizes["num_updates"] * sizes["batch"],
                   gradient_steps=sizes["critic_steps"],
                   train_seconds=wall, compile_seconds=logger.t0 - t,
                   steps_per_second=sizes["num_updates"] * sizes["batch"] * config["num_seeds"] / wall,
                   device=str(jax.devices()[0].device_kind), backend=jax.default_backend())
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_run(run_dir)
    print(f"Final eval return {summary['final_eval_mean']:.1f} ± {summary['final_eval_std']:.1f} "
          f"({len(finals)} seed(s)) after {wall:.0f}s; outputs in {run_dir}")
    if wandb_run is not None:
        wandb_run.summary.update(summary)
        wandb_run.finish()
    return summary


def config_from_hydra(cfg) -> dict:
    config = OmegaConf.to_container(cfg, resolve=True)
    config["alg"]["total_timesteps"] = int(float(config["alg"]["total_timesteps"]))
    return config


if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="td3_playground")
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
