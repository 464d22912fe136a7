"""PQN on Atari through envpool, written for reading (one seed, plain Python loops).

The same algorithm, defaults and config as purejaxql/pqn_atari.py, without the machinery that
makes that script fast. There, envpool runs through its XLA interface and all of training is one
jitted function. Here envpool is used through its plain Python API (gymnasium-style
`env.reset()` / `env.step(actions)` on NumPy arrays), called from a Python loop; only the action
selection (Q forward pass + epsilon-greedy), the target computation and one gradient step are
`jax.jit`-ed, and Python loops run the updates, rollout steps, epochs and minibatches.

PQN in one paragraph: act epsilon-greedily in many parallel environments for a short rollout,
compute Q(lambda) returns for it with the current network (no target network), then take a few
epochs of shuffled minibatch steps on 0.5 (Q(s, a) - G)^2 and throw the rollout away (no replay
buffer). LayerNorm after every hidden layer is what keeps this stable without a target network.

Envpool's bookkeeping (see pqn_atari.py): the step where an episode ends returns the true final
observation; the NEXT step is a "reset step" that ignores the action and returns the first
observation of the new episode with reward 0. It is no transition of the MDP, so it is masked
out of the loss. With episodic life a life loss is a terminal for learning, while scores are
reported over whole games (info["terminated"] or a truncation) with the raw rewards of
info["reward"]; envpool's reward_clip gives learning the clipped rewards.

    python purejaxql/simplified/pqn_atari_simple.py env=Pong-v5
    python purejaxql/simplified/pqn_atari_simple.py env=LunarLander-v3 alg.total_timesteps=2e6
"""

import time
from pathlib import Path
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "config")


# The network, with the same modules and names as pqn_atari.py so that the same parameters drive
# both: the Nature CNN (Mnih et al., 2015) on [..., C, H, W] uint8 frames, or an MLP on vector
# observations, LayerNorm + ReLU after every hidden layer, then one Q-value per action.
class NatureCNN(nn.Module):
    @nn.compact
    def __call__(self, x):
        x = jnp.moveaxis(x, -3, -1).astype(jnp.float32) / 255.0  # channels last, in [0, 1]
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
    num_actions: int
    image: bool
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        x = NatureCNN()(obs) if self.image else MLP(self.hidden)(obs)
        return nn.Dense(self.num_actions)(x)


# Q(lambda) returns, backwards through the rollout (next_q [T, N, A] is Q(s'_t, .)):
#   G_t = r_t + gamma (1 - terminal_t) [(1 - lam_t) max_a Q(s'_t, a) + lam_t G_{t+1}]
# with lam_t = 0 where the episode ended or the rollout ends, so the trace never crosses into
# another episode and the last step bootstraps from its own next state.
def q_lambda_returns(reward, next_q, terminated, done, gamma, lam):
    value = next_q.max(-1)
    lam_t = jnp.where(done, 0.0, lam).at[-1].set(0.0)
    terminated = terminated.astype(jnp.float32)
    g, out = value[-1], []
    for t in reversed(range(reward.shape[0])):  # unrolled: rollouts are short
        g = reward[t] + gamma * (1.0 - terminated[t]) * ((1 - lam_t[t]) * value[t] + lam_t[t] * g)
        out.append(g)
    return jnp.stack(out[::-1])


# s'_t is the observation step t returned: the true final one where an episode ended (so a
# truncated episode bootstraps from its real last state; a termination has no future anyway).
def rollout_targets(network, params, next_obs, reward, terminated, done, gamma, lam):
    return q_lambda_returns(reward, network.apply(params, next_obs), terminated, done, gamma, lam)


# 0.5 squared TD error, averaged over the valid transitions only (reset steps have valid = 0).
def td_loss(network, params, obs, action, target, valid):
    q = jnp.take_along_axis(network.apply(params, obs), action[:, None], axis=-1)[:, 0]
    valid = valid.astype(jnp.float32)
    return 0.5 * jnp.sum(valid * (q - target) ** 2) / jnp.maximum(valid.sum(), 1.0)


def make_env(config):
    """The envpool, given only the env_kwargs it takes (Atari settings mean nothing to a vector
    env); env j gets env seed seed * num_envs + j, as seed `seed` of pqn_atari.py."""
    if config.get("env_backend", "auto") == "ale":
        raise SystemExit("This readable script steps envpool only; env_backend=ale (ale-py's "
                         "vector env) is purejaxql/pqn_atari.py's.")
    import envpool

    name, n = config["env"], config["alg"]["num_envs"]
    accepted = set(envpool.make_spec(name).config._fields)
    kwargs = {k: v for k, v in (config.get("env_kwargs") or {}).items()
              if v is not None and k in accepted}
    return envpool.make(name, env_type="gymnasium", num_envs=n, batch_size=n,
                        env_seed=[config["seed"] * n + j for j in range(n)],
                        num_threads=config["env_threads"], **kwargs)


def train(config):
    """Train one seed; returns the Q-network parameters and a list of per-log metric dicts."""
    alg, seed = config["alg"], config["seed"]
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    env = make_env(config)
    num_envs, num_steps, gamma, lam = alg["num_envs"], alg["num_steps"], alg["gamma"], alg["lam"]
    batch = num_envs * num_steps
    num_updates = int(float(alg["total_timesteps"])) // batch
    log_every = max(1, num_updates // config["num_logs"])
    obs_shape = env.observation_space.shape
    num_actions = int(env.action_space.n)
    network = QNetwork(num_actions, image=len(obs_shape) == 3, hidden=tuple(alg["mlp_hidden"]))

    # Exploration: epsilon-greedy, epsilon linear from eps_start to eps_finish over the first
    # eps_decay fraction of training. One jitted call per env step: Q forward + action choice.
    @jax.jit
    def act(params, obs, rng, eps):
        rng, k_explore, k_action = jax.random.split(rng, 3)
        q = network.apply(params, obs)
        random_action = jax.random.randint(k_action, q.shape[:-1], 0, num_actions)
        explore = jax.random.uniform(k_explore, q.shape[:-1]) < eps
        return jnp.where(explore, random_action, q.argmax(-1)), rng

    targets = jax.jit(lambda params, *traj: rollout_targets(network, params, *traj, gamma, lam))

    # RAdam on clipped gradients; the learning rate decays linearly to 0 over all gradient steps.
    grad_steps = num_updates * alg["num_epochs"] * alg["num_minibatches"]
    lr = alg["lr"]
    if alg["lr_linear_decay"]:
        decay = optax.linear_schedule(alg["lr"], 0.0, grad_steps)
        lr = lambda count: jnp.maximum(decay(count), 0.0)  # noqa: E731
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.radam(lr))

    @jax.jit
    def gradient_step(params, opt_state, data, idx):
        mb = jax.tree.map(lambda x: x[idx], data)
        loss, grads = jax.value_and_grad(td_loss, argnums=1)(
            network, params, mb["obs"], mb["action"], mb["target"], mb["valid"])
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    rng = jax.random.PRNGKey(seed)
    rng, k_net = jax.random.split(rng)
    obs, _ = env.reset()
    params = network.init(k_net, jnp.asarray(obs[:1]))
    opt_state = tx.init(params)
    prev_done = np.zeros(num_envs, bool)  # the last step ended an episode: next is a reset step
    score = np.zeros(num_envs)  # raw score of each env's current game
    recent_scores, history, t0 = [], [], time.time()

    for update in range(num_updates):
        eps = alg["eps_start"] + (alg["eps_finish"] - alg["eps_start"]) * min(
            update / num_updates / alg["eps_decay"], 1.0)
        # 1. Rollout: num_steps steps of all envs with the current network.
        traj = {k: [] for k in ("obs", "action", "reward", "terminated", "done", "valid")}
        for _ in range(num_steps):
            action, rng = act(params, obs, rng, eps)
            action = np.asarray(action, np.int32)
            next_obs, reward, term, trunc, info = env.step(action)
            raw = info.get("reward", reward)  # unclipped reward (Atari), for reporting only
            game_over = info.get("terminated", term).astype(bool) | trunc  # the whole game ended
            score += raw
            recent_scores += list(score[game_over])
            score[game_over] = 0.0
            for k, v in zip(traj, (obs, action, reward, term, term | trunc, ~prev_done)):
                traj[k].append(np.array(v))  # copies: envpool may reuse its buffers
            obs, prev_done = np.array(next_obs), term | trunc
        traj = {k: np.stack(v) for k, v in traj.items()}  # [T, N, ...]

        # 2. Targets, once per rollout with the current network. s'_t is obs_{t+1} (and for the
        # last step the obs we act on next); at a reset step s'_t is a new episode's first frame,
        # but that transition is masked, and lam_t = 0 cuts the trace at every episode end.
        next_obs = np.concatenate([traj["obs"][1:], obs[None]])
        traj["target"] = targets(params, next_obs, traj["reward"], traj["terminated"],
                                 traj["done"])
        data = {k: jnp.asarray(traj[k]) for k in ("obs", "action", "target", "valid")}
        data = jax.tree.map(lambda x: x.reshape((batch,) + x.shape[2:]), data)

        # 3. A few epochs of shuffled minibatch gradient steps, then the rollout is thrown away.
        for _ in range(alg["num_epochs"]):
            rng, k_perm = jax.random.split(rng)
            perm = np.asarray(jax.random.permutation(k_perm, batch))
            for idx in np.split(perm, alg["num_minibatches"]):
                params, opt_state, loss = gradient_step(params, opt_state, data, idx)

        if (update + 1) % log_every == 0 or update + 1 == num_updates:
            steps = (update + 1) * batch
            mean_score = float(np.mean(recent_scores)) if recent_scores else float("nan")
            history.append(dict(env_steps=steps, score=mean_score, games=len(recent_scores),
                                loss=float(loss), epsilon=eps,
                                target_mean=float(np.mean(np.asarray(traj["target"])[traj["valid"]]))))
            print(f"[{config['env']}] {steps:,} env steps | {steps / (time.time() - t0):,.0f} "
                  f"steps/s | mean raw score {mean_score:.1f} over {len(recent_scores)} games | "
                  f"epsilon {eps:.3f} | td loss {float(loss):.4f}", flush=True)
            recent_scores = []
    return params, history


if __name__ == "__main__":
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="pqn_atari")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        train(OmegaConf.to_container(cfg, resolve=True))

    main()
