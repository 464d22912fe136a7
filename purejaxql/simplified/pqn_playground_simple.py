"""Actor-critic PQN on MuJoCo Playground, written for reading (one seed, plain Python loops).

The same algorithm, defaults and config as purejaxql/pqn_playground.py, without the machinery that
makes that script fast: here only the rollout, the target computation and one gradient step are
jitted, and Python loops run the updates, epochs and minibatches. It runs the DM Control tasks as
that script does; for locomotion and manipulation it lacks that script's domain randomisation,
env.overrides and env.menagerie_path (use the full script there).

PQN in one paragraph: collect a short rollout from many parallel environments, compute Q(lambda)
returns for it with the current critic (no target network), then take a few epochs of minibatch
gradient steps on it and throw it away (no replay buffer). LayerNorm in every network keeps this
stable. For continuous actions a deterministic actor pi(s) is trained to maximise Q(s, pi(s)),
exploration adds Gaussian noise of decaying size, and a penalty keeps the actor from moving far
from the action it took when the data was collected.

    python purejaxql/simplified/pqn_playground_simple.py env=CartpoleSwingup
"""

import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "config" / "playground")


# Networks: an MLP with LayerNorm + ReLU after every hidden layer. The critic is an ensemble of
# K such networks (their mean is the Q estimate), each fed the observation and the action.
class MLP(nn.Module):
    hidden: tuple

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.LayerNorm()(nn.Dense(width)(x)))
        return x


class Actor(nn.Module):
    hidden: tuple
    action_dim: int
    low: float = -1.0
    high: float = 1.0

    @nn.compact
    def __call__(self, obs):  # tanh squashes into the action bounds
        x = jnp.tanh(nn.Dense(self.action_dim)(MLP(self.hidden)(obs)))
        return self.low + (x + 1.0) * 0.5 * (self.high - self.low)


class Critic(nn.Module):
    hidden: tuple

    @nn.compact
    def __call__(self, obs, action):
        return nn.Dense(1)(MLP(self.hidden)(jnp.concatenate([obs, action], -1)))[..., 0]


class CriticEnsemble(nn.Module):
    hidden: tuple
    num_critics: int

    @nn.compact
    def __call__(self, obs, action):
        return nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=0, axis_size=self.num_critics)(self.hidden)(obs, action)


# Observations are normalised with a running mean and variance, updated once per rollout.
def update_stats(stats, x):
    mean, var, count = stats
    x = x.reshape((-1,) + mean.shape)
    n, delta = x.shape[0], x.mean(0) - mean
    total = count + n
    m2 = var * count + x.var(0) * n + delta**2 * count * n / total
    return mean + delta * n / total, m2 / total, total


def normalize(stats, x):
    return jnp.clip((x - stats[0]) / jnp.sqrt(stats[1] + 1e-8), -10.0, 10.0)


# Q(lambda) returns, backwards through the rollout:
#   G_t = r_t + gamma (1 - terminal_t) [(1 - lam_t) V(s'_t) + lam_t G_{t+1}]
# with lam_t = 0 where the episode ended or the rollout ends, so the trace never crosses into
# another episode and the last step bootstraps from its own next state.
def q_lambda_returns(reward, value, terminal, done, gamma, lam):
    lam_t = jnp.where(done, 0.0, lam).at[-1].set(0.0)
    g, out = value[-1], []
    for t in reversed(range(reward.shape[0])):  # unrolled: rollouts are short
        g = reward[t] + gamma * (1.0 - terminal[t]) * ((1 - lam_t[t]) * value[t] + lam_t[t] * g)
        out.append(g)
    return jnp.stack(out[::-1])


# Losses: Huber to the targets for every critic; for the actor, -Q(s, pi(s)) plus
# beta * max(0, |pi(s) - a~| - tau)^2, with a~ the noise-free action taken at collection.
def critic_loss(critic, params, obs, action, target):
    values = critic.apply(params, obs.get("critic", obs["actor"]), action)
    return optax.huber_loss(values, target).mean(-1).sum()


def actor_loss(actor, critic, params, critic_params, obs, ref_action, beta, tau, scale):
    action = actor.apply(params, obs["actor"])
    value = critic.apply(critic_params, obs.get("critic", obs["actor"]), action).mean(0)
    excess = jnp.maximum(jnp.abs(action - ref_action) / scale - tau, 0.0)
    return (-value + beta * (excess**2).mean(-1)).mean()


def train(config, env, episode_length):
    alg, seed = config["alg"], config["seed"]
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    num_envs, num_steps, gamma, lam = alg["num_envs"], alg["num_steps"], alg["gamma"], alg["lam"]
    batch = num_envs * num_steps
    # As in pqn_playground.py: whole evaluation intervals only, so the update count is rounded
    # down to a multiple of num_evals (the DM Control preset trains 1520 updates, not 1525).
    updates = int(alg["total_timesteps"]) // batch
    if updates < 1:
        raise ValueError(f"alg.total_timesteps is smaller than one update ({batch} env steps = "
                         f"num_envs x num_steps); raise it or use fewer envs or steps.")
    num_evals = min(config["num_evals"], updates)
    eval_every = updates // num_evals
    num_updates = eval_every * num_evals
    low, high = float(alg["action_low"]), float(alg["action_high"])
    scale = (high - low) / 2
    actor = Actor(tuple(alg["actor_hidden"]), env.action_size, low, high)
    critic = CriticEnsemble(tuple(alg["critic_hidden"]), alg["num_critics"])

    # Dict observations (locomotion): the actor sees one entry, the critic a privileged one.
    def split(obs):
        if isinstance(obs, dict):
            return {"actor": obs[config["env"]["actor_obs_key"]],
                    "critic": obs[config["env"]["critic_obs_key"]]}
        return {"actor": obs}

    def norm(stats, obs):
        return {k: normalize(stats[k], v) for k, v in obs.items()} if alg["normalize_obs"] else obs

    def pi(params, stats, obs):
        return actor.apply(params, norm(stats, obs)["actor"])

    def q(params, stats, obs, action):
        obs = norm(stats, obs)
        return critic.apply(params, obs.get("critic", obs["actor"]), action).mean(0)

    def explore(rng, action, sigma):
        return jnp.clip(action + sigma * scale * jax.random.normal(rng, action.shape), low, high)

    # Environments: when an episode ends (termination, or the time limit) the env restarts from
    # its start state, but we keep the true final observation: a time-limit end is not a
    # terminal state, so its target still bootstraps from the value of that final observation.
    def env_step(carry, action):
        state, first, steps = carry
        nxt = jax.vmap(env.step)(state, action)
        steps = steps + 1
        terminated = nxt.done.astype(bool)
        done = terminated | (steps >= episode_length)
        where = lambda a, b: b if a.ndim == 0 or a.shape[0] != num_envs else jnp.where(  # noqa: E731
            done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
        state = jax.tree.map(where, first.replace(info=nxt.info, metrics=nxt.metrics), nxt)
        return (state, first, jnp.where(done, 0, steps)), (split(nxt.obs), nxt.reward, terminated, done)

    @jax.jit
    def rollout(actor_params, stats, env_carry, rng, sigma):
        def step(env_carry, rng):
            obs = split(env_carry[0].obs)
            det = pi(actor_params, stats, obs)  # noise-free action, kept for the actor penalty
            action = explore(rng, det, sigma)
            env_carry, (next_obs, reward, terminated, done) = env_step(env_carry, action)
            return env_carry, dict(obs=obs, action=action, det=det, reward=reward,
                                   next_obs=next_obs, terminated=terminated, done=done)

        return jax.lax.scan(step, env_carry, jax.random.split(rng, num_steps))

    # Targets: V(s') = Q(s', pi(s')), or Q at the action actually taken next.
    @jax.jit
    def targets(actor_params, critic_params, stats, traj, rng, sigma, reward_std):
        if alg["bootstrap"] == "greedy":
            boot = pi(actor_params, stats, traj["next_obs"])
        else:
            fresh = explore(rng, pi(actor_params, stats, traj["next_obs"]), sigma)
            nxt = jnp.concatenate([traj["action"][1:], fresh[-1:]])
            boot = jnp.where(traj["done"][..., None], fresh, nxt)
        value = q(critic_params, stats, traj["next_obs"], boot)
        terminal = traj["done"] if alg["truncation"] == "terminal" else traj["terminated"]
        return q_lambda_returns(traj["reward"] / reward_std, value, terminal, traj["done"], gamma, lam)

    lr = optax.linear_schedule(alg["lr_start"], alg["lr_end"],
                               num_updates * alg["num_epochs"] * alg["num_minibatches"])
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.radam(lr))

    @jax.jit
    def gradient_step(actor_params, critic_params, actor_opt, critic_opt, stats, mb):
        obs = norm(stats, mb["obs"])
        grads = jax.grad(critic_loss, argnums=1)(critic, critic_params, obs, mb["action"], mb["target"])
        updates, critic_opt = tx.update(grads, critic_opt, critic_params)
        critic_params = optax.apply_updates(critic_params, updates)
        grads = jax.grad(actor_loss, argnums=2)(actor, critic, actor_params, critic_params, obs,
                                                mb["det"], alg["penalty_beta"], alg["penalty_tau"], scale)
        updates, actor_opt = tx.update(grads, actor_opt, actor_params)
        return optax.apply_updates(actor_params, updates), critic_params, actor_opt, critic_opt

    @jax.jit
    def evaluate(actor_params, stats, rng):  # one episode of the noise-free policy per env
        n = alg["num_eval_envs"]
        state = jax.vmap(env.reset)(jax.random.split(rng, n))

        def step(carry, _):
            state, ret, alive = carry
            nxt = jax.vmap(env.step)(state, pi(actor_params, stats, split(state.obs)))
            return (nxt, ret + alive * nxt.reward, alive * (1 - nxt.done)), None

        (_, ret, _), _ = jax.lax.scan(step, (state, jnp.zeros(n), jnp.ones(n)), None, episode_length)
        return ret.mean()

    # Initialise networks, optimisers, normalisers and the environments.
    rng = jax.random.PRNGKey(seed)
    rng, k_actor, k_critic, k_env = jax.random.split(rng, 4)
    first = jax.jit(jax.vmap(env.reset))(jax.random.split(k_env, num_envs))
    obs0 = jax.tree.map(lambda x: x[0], split(first.obs))
    actor_params = actor.init(k_actor, obs0["actor"])
    critic_params = critic.init(k_critic, obs0.get("critic", obs0["actor"]), jnp.zeros(env.action_size))
    actor_opt, critic_opt = tx.init(actor_params), tx.init(critic_params)
    stats = {k: (jnp.zeros(v.shape), jnp.ones(v.shape), 1e-4) for k, v in obs0.items()}
    reward_stats, disc_return = (jnp.zeros(()), jnp.ones(()), 1e-4), jnp.zeros(num_envs)
    env_carry = (first, first, jnp.zeros(num_envs, jnp.int32))

    t0, history = time.time(), []
    for update in range(num_updates):
        sigma = alg["sigma_start"] + (alg["sigma_end"] - alg["sigma_start"]) * min(
            update / num_updates / alg["sigma_decay_fraction"], 1.0)
        rng, k_roll, k_boot = jax.random.split(rng, 3)
        env_carry, traj = rollout(actor_params, stats, env_carry, k_roll, sigma)

        # Reward scale: running std of the discounted return (only if normalize_reward).
        returns = []
        for t in range(num_steps):
            disc_return = disc_return * gamma + traj["reward"][t]
            returns.append(disc_return)
            disc_return = jnp.where(traj["done"][t], 0.0, disc_return)
        reward_stats = update_stats(reward_stats, jnp.stack(returns))
        reward_std = jnp.sqrt(reward_stats[1] + 1e-8) if alg["normalize_reward"] else 1.0
        stats = {k: update_stats(stats[k], traj["obs"][k]) for k in stats}

        traj["target"] = targets(actor_params, critic_params, stats, traj, k_boot, sigma, reward_std)
        data = {k: traj[k] for k in ("obs", "action", "det", "target")}
        data = jax.tree.map(lambda x: x.reshape((batch,) + x.shape[2:]), data)
        for _ in range(alg["num_epochs"]):
            rng, k_perm = jax.random.split(rng)
            perm = np.asarray(jax.random.permutation(k_perm, batch))
            for idx in np.split(perm, alg["num_minibatches"]):
                mb = jax.tree.map(lambda x: x[idx], data)
                actor_params, critic_params, actor_opt, critic_opt = gradient_step(
                    actor_params, critic_params, actor_opt, critic_opt, stats, mb)

        if (update + 1) % eval_every == 0:
            rng, k_eval = jax.random.split(rng)
            ret = float(evaluate(actor_params, stats, k_eval))
            steps = (update + 1) * batch
            history.append((steps, ret))
            print(f"{steps:,} env steps | {steps / (time.time() - t0):,.0f} steps/s | "
                  f"eval return {ret:.1f} | sigma {sigma:.2f}", flush=True)
    return actor_params, critic_params, stats, history


if __name__ == "__main__":
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="pqn_playground")
    def main(cfg):
        from mujoco_playground import registry

        config = OmegaConf.to_container(cfg, resolve=True)
        env_cfg = registry.get_default_config(config["env"]["name"])
        env_cfg.impl = config["env"]["impl"]
        if env_cfg.impl == "warp":  # MuJoCo Warp where it installs, else pure-JAX MJX
            try:
                import warp  # noqa: F401
            except Exception:
                print("env.impl=warp is unavailable here; using env.impl=jax.")
                env_cfg.impl = "jax"
        env = registry.load(config["env"]["name"], config=env_cfg)
        if env_cfg.impl == "warp":  # silence Warp's per-step notes on the capped solver iterations
            model = env.unwrapped._mjx_model
            quiet = model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=0))
            env.unwrapped._mjx_model = model.replace(opt=quiet)
        train(config, env, int(env_cfg.episode_length))

    main()
