"""PQN on the MinAtar games of gymnax, written for reading (one seed, plain Python loops).

The same algorithm, defaults and config as purejaxql/pqn_minatar.py, without the machinery that
makes that script fast: here only the rollout, the target computation, one gradient step and the
greedy evaluation are jitted, and Python loops run the updates, epochs and minibatches.

PQN in one paragraph: act epsilon-greedily in many parallel environments for a short rollout,
compute Q(lambda) returns for it with the current network (no target network), then take a few
epochs of shuffled minibatch steps on 0.5 (Q(s, a) - G)^2 and throw the rollout away (no replay
buffer). LayerNorm after every hidden layer is what keeps this stable without a target network.

    python purejaxql/simplified/pqn_minatar_simple.py env=Breakout-MinAtar
"""

import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "config")


# The authors' MinAtar network: one 3x3 'VALID' conv and one dense layer, each followed by
# LayerNorm and ReLU, then one Q-value per action. The 0/1 observation planes go in unscaled.
class QNetwork(nn.Module):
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


# Q(lambda) returns, backwards through the rollout:
#   G_t = r_t + gamma (1 - terminal_t) [(1 - lam_t) max_a Q(s'_t, a) + lam_t G_{t+1}]
# with lam_t = 0 where the episode ended or the rollout ends, so the trace never crosses into
# another episode and the last step bootstraps from its own next state.
def q_lambda_returns(reward, value, terminal, done, gamma, lam):
    lam_t = jnp.where(done, 0.0, lam).at[-1].set(0.0)
    terminal = terminal.astype(jnp.float32)
    g, out = value[-1], []
    for t in reversed(range(reward.shape[0])):  # unrolled: rollouts are short
        g = reward[t] + gamma * (1.0 - terminal[t]) * ((1 - lam_t[t]) * value[t] + lam_t[t] * g)
        out.append(g)
    return jnp.stack(out[::-1])


# The value of s'_t is max_a Q(s'_t, a) of the *true* next observation, also where the episode
# ended. A termination has no future (terminal); a time-limit end is not a terminal state, so it
# still bootstraps, unless truncation='terminal' asks to treat it like a termination.
def rollout_targets(network, params, traj, gamma, lam, truncation="bootstrap"):
    done = traj["terminated"] | traj["truncated"]
    value = network.apply(params, traj["next_obs"]).max(-1)
    terminal = done if truncation == "terminal" else traj["terminated"]
    return q_lambda_returns(traj["reward"], value, terminal, done, gamma, lam)


def td_loss(network, params, obs, action, target):
    q = jnp.take_along_axis(network.apply(params, obs), action[:, None], axis=-1)[:, 0]
    return 0.5 * jnp.mean((q - target) ** 2)


def train(config, env=None):
    """Train one seed; returns the Q-network parameters and [(env steps, eval return)]."""
    import gymnax

    alg, seed = config["alg"], config["seed"]
    game, game_params = gymnax.make(config["env"]) if env is None else env
    num_envs, num_steps, gamma, lam = alg["num_envs"], alg["num_steps"], alg["gamma"], alg["lam"]
    batch = num_envs * num_steps
    num_updates = int(float(alg["total_timesteps"])) // batch
    eval_every = max(1, num_updates // config["num_evals"])
    max_steps = int(game_params.max_steps_in_episode)
    num_actions = game.action_space(game_params).n
    network = QNetwork(num_actions, alg["conv_filters"], alg["conv_kernel"], alg["hidden"])

    # Environments: we call the game's raw reset/step and count episode steps ourselves, so that
    # a termination (the game's own end) and a time-limit truncation are told apart, and the
    # true final observation s'_t is kept before the env restarts.
    def reset(rng, n):
        obs, state = jax.vmap(game.reset_env, in_axes=(0, None))(jax.random.split(rng, n), game_params)
        return state, obs.astype(jnp.float32), jnp.zeros(n, jnp.int32)

    def env_step(env_state, action, rng):
        state, _, steps = env_state
        k_step, k_reset = jax.random.split(rng)
        n = action.shape[0]
        out = jax.vmap(game.step_env, in_axes=(0, 0, 0, None))(
            jax.random.split(k_step, n), state, action, game_params)
        next_obs, state, reward, terminated = out[0].astype(jnp.float32), out[1], out[2], out[3]
        env_trunc = out[4] if len(out) == 6 else False  # some gymnax versions report a time limit
        terminated, steps = terminated.astype(bool), steps + 1
        truncated = ((steps >= max_steps) | env_trunc) & ~terminated
        done = terminated | truncated
        fresh = reset(k_reset, n)
        where = lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
        state = jax.tree.map(where, fresh[0], state)
        obs = where(fresh[1], next_obs)
        return (state, obs, jnp.where(done, 0, steps)), (next_obs, reward, terminated, truncated)

    # Exploration: epsilon-greedy, epsilon linear from eps_start to eps_end over the first
    # eps_decay_fraction of training.
    def eps_greedy(rng, q, eps):
        k_explore, k_action = jax.random.split(rng)
        random_action = jax.random.randint(k_action, q.shape[:1], 0, num_actions)
        return jnp.where(jax.random.uniform(k_explore, q.shape[:1]) < eps, random_action,
                         q.argmax(-1))

    @jax.jit
    def rollout(params, env_state, rng, eps):
        def step(env_state, rng):
            k_act, k_env = jax.random.split(rng)
            obs = env_state[1]
            action = eps_greedy(k_act, network.apply(params, obs), eps)
            env_state, (next_obs, reward, terminated, truncated) = env_step(env_state, action, k_env)
            return env_state, dict(obs=obs, action=action, reward=reward, next_obs=next_obs,
                                   terminated=terminated, truncated=truncated)

        return jax.lax.scan(step, env_state, jax.random.split(rng, num_steps))

    targets = jax.jit(lambda params, traj: rollout_targets(network, params, traj, gamma, lam,
                                                           alg["truncation"]))

    # RAdam on clipped gradients, learning rate annealed linearly over all gradient steps.
    lr = optax.linear_schedule(alg["lr"], alg["lr_end"],
                               num_updates * alg["num_epochs"] * alg["num_minibatches"])
    tx = optax.chain(optax.clip_by_global_norm(alg["max_grad_norm"]), optax.radam(lr))

    @jax.jit
    def gradient_step(params, opt_state, data, idx):
        mb = jax.tree.map(lambda x: x[idx], data)
        loss, grads = jax.value_and_grad(td_loss, argnums=1)(network, params, mb["obs"],
                                                             mb["action"], mb["target"])
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    @jax.jit
    def evaluate(params, rng):  # one greedy episode per eval env, at most the time limit
        n = alg["num_eval_envs"]
        rng, k_reset = jax.random.split(rng)

        def body(carry):
            env_state, ret, alive, t, rng = carry
            rng, key = jax.random.split(rng)
            action = network.apply(params, env_state[1]).argmax(-1)
            env_state, (_, reward, terminated, truncated) = env_step(env_state, action, key)
            return env_state, ret + alive * reward, alive & ~(terminated | truncated), t + 1, rng

        carry = (reset(k_reset, n), jnp.zeros(n), jnp.ones(n, bool), jnp.asarray(0), rng)
        carry = jax.lax.while_loop(lambda c: c[2].any() & (c[3] < max_steps), body, carry)
        return carry[1].mean()

    # Initialise the network, the optimiser and the environments.
    rng = jax.random.PRNGKey(seed)
    rng, k_net, k_env = jax.random.split(rng, 3)
    env_state = jax.jit(reset, static_argnums=1)(k_env, num_envs)
    params = network.init(k_net, env_state[1][0])
    opt_state = tx.init(params)

    t0, history = time.time(), []
    for update in range(num_updates):
        eps = alg["eps_start"] + (alg["eps_end"] - alg["eps_start"]) * min(
            update / num_updates / alg["eps_decay_fraction"], 1.0)
        rng, k_roll = jax.random.split(rng)
        env_state, traj = rollout(params, env_state, k_roll, eps)
        traj["target"] = targets(params, traj)  # once per rollout, with the current network
        data = {k: traj[k] for k in ("obs", "action", "target")}
        data = jax.tree.map(lambda x: x.reshape((batch,) + x.shape[2:]), data)
        for _ in range(alg["num_epochs"]):
            rng, k_perm = jax.random.split(rng)
            perm = np.asarray(jax.random.permutation(k_perm, batch))
            for idx in np.split(perm, alg["num_minibatches"]):
                params, opt_state, loss = gradient_step(params, opt_state, data, idx)

        if (update + 1) % eval_every == 0 or update + 1 == num_updates:
            rng, k_eval = jax.random.split(rng)
            ret = float(evaluate(params, k_eval))
            steps = (update + 1) * batch
            history.append((steps, ret))
            print(f"{steps:,} env steps | {steps / (time.time() - t0):,.0f} steps/s | "
                  f"eval return {ret:.2f} | epsilon {eps:.2f} | td loss {float(loss):.4f}",
                  flush=True)
    return params, history


if __name__ == "__main__":
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="pqn_minatar")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        train(OmegaConf.to_container(cfg, resolve=True))

    main()
