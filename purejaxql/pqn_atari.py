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

Environments run in envpool through its XLA interface, so the whole of training is one jitted
function (lax.scan over logging chunks, over updates, over rollout steps, epochs and
minibatches). Seeds are vmapped: one pool of num_seeds * num_envs envs, seed i owning envs
[i * num_envs, (i + 1) * num_envs). Envpool's episode bookkeeping, as measured on 1.2.5:

  * At the step where an episode ends (done = terminated | truncated) envpool returns the true
    final observation; it resets on the NEXT step, which ignores the action and returns the
    first observation of the new episode with reward 0. That "reset step" is no transition of
    the MDP and is masked out of the loss (valid_t = not done_{t-1}). So s'_t is always the
    observation returned by step t, and truncated episodes bootstrap from their true final
    state. Its value max_a Q(s'_t, a) is the Q computed to act at step t + 1 (same network).
  * With episodic life a life loss sets terminated (a terminal for learning, lam cut and no
    bootstrap). The next step is again a reset step (action ignored, reward 0), but a soft one:
    the game goes on, info["elapsed_step"] is not reset and the frame stack continues. The end
    of the game, which scores are reported over, is info["terminated"] or a truncation.
  * info["reward"] is the raw, unclipped reward: reported scores use it, learning the clipped one.

    python purejaxql/pqn_atari.py env=Pong-v5
    python purejaxql/pqn_atari.py env=Breakout-v5 alg.lr=1e-4 num_seeds=3 wandb.mode=online
    python purejaxql/pqn_atari.py env=LunarLander-v3 alg.total_timesteps=2000000
"""

import csv
import difflib
import json
import math
import time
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

# game: (random, human) scores of Mnih et al. (2015), as used by Agent57 (Badia et al., 2020).
ATARI_REFERENCE_SCORES = {
    "Alien": (227.8, 7127.7), "Amidar": (5.8, 1719.5), "Assault": (222.4, 742.0),
    "Asterix": (210.0, 8503.3), "Asteroids": (719.1, 47388.7), "BeamRider": (363.9, 16926.5),
    "Boxing": (0.1, 12.1), "Breakout": (1.7, 30.5), "Enduro": (0.0, 860.5),
    "Freeway": (0.0, 29.6), "Frostbite": (65.2, 4334.7), "MontezumaRevenge": (0.0, 4753.3),
    "MsPacman": (307.3, 6951.6), "Pong": (-20.7, 14.6), "Qbert": (163.9, 13455.0),
    "Seaquest": (68.4, 42054.7), "SpaceInvaders": (148.0, 1668.7), "Venture": (0.0, 1187.5),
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
    for key in ("num_seeds", "num_logs"):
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
    if not 0.0 < alg["eps_decay"] <= 1.0:
        raise ConfigError(f"alg.eps_decay must lie in (0, 1], got {alg['eps_decay']!r}.")
    for key in ("gamma", "lam", "eps_start", "eps_finish"):
        if not 0.0 <= alg[key] <= 1.0:
            raise ConfigError(f"alg.{key} must lie in [0, 1], got {alg[key]!r}.")
    if config["wandb"]["mode"] not in ("disabled", "offline", "online"):
        raise ConfigError(f"wandb.mode must be 'disabled', 'offline' or 'online', "
                          f"got {config['wandb']['mode']!r}.")


def atari_names() -> list[str]:
    from envpool.registration import registry

    return sorted(n for n, spec in registry.specs.items() if spec[0] == "envpool.atari")


def check_env_name(name: str) -> None:
    import envpool

    valid = envpool.list_all_envs()
    if name in valid:
        return
    close = difflib.get_close_matches(name, valid, n=3)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    raise ConfigError(
        f"Unknown env '{name}'{hint}; valid Atari names are: {', '.join(atari_names())}; "
        f"envpool.list_all_envs() lists all {len(valid)} envpool names, of which those with "
        f"discrete actions and image or vector observations (such as LunarLander-v3 and "
        f"CartPole-v1) work here too."
    )


class EnvInfo(NamedTuple):
    obs_shape: tuple
    obs_dtype: Any
    num_actions: int
    kwargs: dict  # what was passed to envpool.make


def env_info(config: dict) -> EnvInfo:
    """Check the env can be used here and resolve its kwargs (those it does not take are dropped:
    the Atari settings of the preset mean nothing to a vector env)."""
    import envpool

    name = config["env"]
    check_env_name(name)
    accepted = set(envpool.make_spec(name).config._fields)
    requested = {k: v for k, v in (config.get("env_kwargs") or {}).items() if v is not None}
    dropped = sorted(set(requested) - accepted)
    if dropped:
        print(f"{name} takes no {', '.join(dropped)}; ignoring these env_kwargs.")
    kwargs = {k: v for k, v in requested.items() if k in accepted}
    spec = envpool.make_spec(name, **kwargs)
    if not hasattr(spec.action_space, "n"):
        raise ConfigError(f"Env '{name}' has a {type(spec.action_space).__name__} action space, "
                          f"but this script needs discrete actions.")
    shape = tuple(spec.observation_space.shape)
    if len(shape) not in (1, 3):
        raise ConfigError(f"Env '{name}' has observations of shape {shape}, but this script takes "
                          f"images (channels, height, width) or flat vectors.")
    return EnvInfo(shape, np.dtype(spec.observation_space.dtype), int(spec.action_space.n), kwargs)


def make_envpool(config: dict, info: EnvInfo):
    """One pool for all seeds; seed i's env j gets env seed (seed + i) * num_envs + j, so seed i of
    a multi-seed run sees the envs of a single-seed run with seed + i."""
    import envpool

    n = config["alg"]["num_envs"]
    env_seed = [(config["seed"] + i) * n + j for i in range(config["num_seeds"]) for j in range(n)]
    return envpool.make(config["env"], env_type="gymnasium", num_envs=len(env_seed),
                        batch_size=len(env_seed), env_seed=env_seed,
                        num_threads=config["env_threads"], **info.kwargs)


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
    handle: jax.Array  # envpool's XLA handle, threaded through every step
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
    valid: jax.Array  # False at envpool's reset steps (the step after done)
    q: jax.Array  # Q(obs, .) used to act; Q(s'_{t-1}, .) for the previous step's target
    game_over: jax.Array  # the game (score episode) ended
    game_score: jax.Array  # raw score of the game that ended (0 elsewhere)
    game_clipped: jax.Array  # its clipped-reward return


def schedule_sizes(config: dict) -> dict:
    """Updates, logging chunks and batch sizes implied by the config."""
    alg = config["alg"]
    batch = alg["num_envs"] * alg["num_steps"]
    num_updates = int(alg["total_timesteps"]) // batch
    num_chunks = min(config["num_logs"], num_updates)
    updates_per_chunk = num_updates // num_chunks
    return dict(batch=batch, minibatch=batch // alg["num_minibatches"], num_chunks=num_chunks,
                updates_per_chunk=updates_per_chunk, num_updates=num_chunks * updates_per_chunk)


def make_train(config: dict, log_fn: Callable | None = None):
    """Return `train(rng) -> (final Runner, metrics [chunks, seeds])`, jit-able.

    Builds the envpool (num_seeds * num_envs envs). Every call of `train` first resets the pool,
    so the same function can run again, but envpool's RNGs carry on: for a bit-identical repeat
    build a new one with make_train. `log_fn(chunk, metrics)` is called on the host after every
    chunk of updates.
    """
    validate(config)
    alg = config["alg"]
    info = env_info(config)
    sizes = schedule_sizes(config)
    num_seeds, num_envs, num_steps = config["num_seeds"], alg["num_envs"], alg["num_steps"]
    env = make_envpool(config, info)
    handle, _, _, xla_step = env.xla()
    env_ids = jnp.arange(num_seeds * num_envs, dtype=jnp.int32)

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

    def update_step(runner: Runner, _):
        ts = runner.ts
        eps = epsilon(runner.update / sizes["num_updates"], alg["eps_start"], alg["eps_finish"],
                      alg["eps_decay"])
        keys = jax.vmap(lambda k: jax.random.split(k, 3))(ts.rng)  # [S, 3, 2]
        ts = ts._replace(rng=keys[:, 0])
        step_keys = jax.vmap(lambda k: jax.random.split(k, num_steps))(keys[:, 1]).swapaxes(0, 1)

        # 1. Rollout: num_steps steps of every env, all seeds in one envpool call per step.
        def env_step(carry, key):  # key [S, 2]
            handle, obs, score, clipped, prev_done = carry
            q = q_all(ts.params, obs)
            action = jax.vmap(eps_greedy, in_axes=(0, 0, None))(key, q, eps).astype(jnp.int32)
            handle, (next_obs, reward, term, trunc, out) = xla_step(
                handle, action.reshape(-1), env_ids)
            reward, term, trunc = per_seed(reward), per_seed(term), per_seed(trunc)
            term, trunc = term.astype(bool), trunc.astype(bool)
            raw = per_seed(out["reward"]) if "reward" in out else reward  # unclipped (Atari)
            game_end = per_seed(out["terminated"]).astype(bool) if "terminated" in out else term
            game_over = game_end | trunc
            score, clipped, done = score + raw, clipped + reward, term | trunc
            tr = Transition(obs, action, reward, term, done, ~prev_done, q, game_over,
                            jnp.where(game_over, score, 0.0), jnp.where(game_over, clipped, 0.0))
            carry = (handle, per_seed(next_obs), jnp.where(game_over, 0.0, score),
                     jnp.where(game_over, 0.0, clipped), done)
            return carry, tr

        carry = (runner.handle, runner.obs, runner.score, runner.clipped_score, runner.prev_done)
        (handle, obs, score, clipped, prev_done), traj = jax.lax.scan(env_step, carry, step_keys)

        # 2. Targets and updates per seed; max_a Q(s'_{T-1}, a) needs one more forward pass.
        last_q = q_all(ts.params, obs)
        traj_s = jax.tree.map(lambda x: x.swapaxes(0, 1), traj)  # [S, T, N, ...]
        ts, m = jax.vmap(learn)(ts, traj_s, last_q, keys[:, 2])
        m.update(games=traj.game_over.sum((0, 2)), score_sum=traj.game_score.sum((0, 2)),
                 clipped_sum=traj.game_clipped.sum((0, 2)), epsilon=jnp.full(num_seeds, eps))
        return Runner(ts, handle, obs, score, clipped, prev_done, runner.update + 1), m

    def finite(tree):
        return jnp.all(jnp.asarray([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))

    def run_chunk(runner: Runner):
        runner, m = jax.lax.scan(update_step, runner, None, sizes["updates_per_chunk"])
        games = m["games"].sum(0)  # per seed
        metrics = {k: m[k].mean(0) for k in ("loss", "q_mean", "target_mean")}
        metrics.update(
            eval_return=m["score_sum"].sum(0) / games,  # NaN where no game ended
            train_return=m["clipped_sum"].sum(0) / games,
            episodes=games, epsilon=m["epsilon"][-1],
            lr=jnp.full(num_seeds, lr(runner.update * alg["num_epochs"] * alg["num_minibatches"])),
            finite_loss=jnp.isfinite(m["loss"]).all(0),
            finite_params=jax.vmap(finite)(runner.ts.params),
        )
        return runner, metrics

    def train(rng):
        ts = jax.vmap(init)(jax.random.split(rng, num_seeds))
        obs = io_callback(
            reset_envs, jax.ShapeDtypeStruct((num_seeds * num_envs,) + info.obs_shape,
                                             info.obs_dtype), ordered=True)
        # the first envpool step must follow the reset: make the handle depend on it
        env_handle, obs = jax.lax.optimization_barrier((jnp.asarray(handle), obs))
        zeros = jnp.zeros((num_seeds, num_envs))
        runner = Runner(ts, env_handle, per_seed(obs), zeros, zeros, zeros.astype(bool),
                        jnp.asarray(0))

        def chunk(runner, i):
            runner, metrics = run_chunk(runner)
            if log_fn is not None:
                jax.debug.callback(log_fn, i, metrics, ordered=True)
            return runner, metrics

        return jax.lax.scan(chunk, runner, jnp.arange(sizes["num_chunks"]))

    return train


# ----------------------------------------------------------------------------------------------
# Logging, run directory, main
# ----------------------------------------------------------------------------------------------

METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "train_return",
                 "human_normalized", "episodes", "loss", "q_mean", "target_mean", "epsilon", "lr"]
FINITE_CHECKS = [("finite_loss", "loss"), ("finite_params", "Q-network parameters")]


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
        self.last_return = float("nan")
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
        for key, name in FINITE_CHECKS:
            bad = np.flatnonzero(~metrics[key].astype(bool))
            if bad.size:
                where = f" (seed {int(seeds[bad[0]])})" if len(seeds) > 1 else ""
                raise FloatingPointError(
                    f"Training diverged: the {name} became NaN/Inf by update {update} "
                    f"(env step {env_steps}){where}; metrics so far are in "
                    f"{self.path or 'memory'}. Try a lower alg.lr or alg.max_grad_norm."
                )


def save_final(runner: Runner, config: dict, run_dir: Path) -> list[Path]:
    """Q-network parameters, one safetensors file per seed."""
    from flax.core import unfreeze
    from flax.traverse_util import flatten_dict
    from safetensors.numpy import save_file

    paths = []
    for i in range(config["num_seeds"]):
        params = unfreeze(jax.tree.map(lambda x: np.asarray(x[i]), runner.ts.params))
        tensors = {f"q/{k}": np.ascontiguousarray(v)
                   for k, v in flatten_dict(params, sep="/").items()}
        path = run_dir / f"params_seed{config['seed'] + i}.safetensors"
        save_file(tensors, str(path))
        paths.append(path)
    return paths


def nan_to_none(values):
    return [None if math.isnan(v) else v for v in values]


def run(config: dict, run_dir: Path) -> dict:
    """Train with `config`, writing config.yaml, metrics.csv, params and summary.json."""
    import yaml

    run_dir.mkdir(parents=True, exist_ok=True)
    validate(config)
    if jax.default_backend() == "cpu":
        print("No GPU found: JAX runs the Q-network on the CPU, which is slow for the Nature CNN; "
              "expect full-size Atari runs to take days (running anyway).")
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
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    print(f"Compiling ({sizes['num_updates']} updates of {sizes['batch']} env steps, "
          f"{config['num_seeds']} seed(s), {sizes['num_chunks']} logging points)...")
    t = time.time()
    compiled = jax.jit(train).lower(jax.random.PRNGKey(config["seed"])).compile()
    print(f"Compiled in {time.time() - t:.0f}s; training.")
    logger.start()
    try:
        runner, _ = jax.block_until_ready(compiled(jax.random.PRNGKey(config["seed"])))
    except Exception as e:  # a callback error (e.g. divergence) arrives wrapped by XLA
        message = str(e)
        if "Training diverged" in message:
            first = message[message.index("Training diverged"):].splitlines()[0]
            raise FloatingPointError(first) from None
        raise
    wall = time.time() - logger.t0
    save_final(runner, config, run_dir)
    # per seed, the score of the games that ended in the last logging period that had any
    seeds = [config["seed"] + i for i in range(config["num_seeds"])]
    finals = []
    for seed in seeds:
        scored = [r for r in logger.rows if r["seed"] == seed and not math.isnan(r["eval_return"])]
        finals.append(scored[-1]["eval_return"] if scored else float("nan"))
    mean = float(np.nanmean(finals)) if np.isfinite(finals).any() else float("nan")
    env_steps = sizes["num_updates"] * sizes["batch"]
    summary = dict(
        env=config["env"], seeds=seeds, final_eval_return=nan_to_none(finals),
        final_eval_mean=nan_to_none([mean])[0],
        final_human_normalized=nan_to_none([human_normalized(config["env"], f) for f in finals]),
        env_steps=env_steps, train_seconds=wall,
        compile_seconds=logger.t0 - t,
        steps_per_second=env_steps * config["num_seeds"] / wall, envpool_interface="xla",
        device=str(jax.devices()[0].device_kind), backend=jax.default_backend())
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"Final return {summary['final_eval_mean']} ({len(finals)} seed(s)) after {wall:.0f}s; "
          f"outputs in {run_dir}")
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

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="pqn_atari")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        config = config_from_hydra(cfg)
        try:
            validate(config)
            check_env_name(config["env"])
            run(config, Path(HydraConfig.get().runtime.output_dir))
        except (ConfigError, FloatingPointError) as e:
            raise SystemExit(str(e)) from None

    main()
