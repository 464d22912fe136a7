"""Small test-side environments behind the Playground env interface used by pqn_playground:
reset(rng) -> State, step(State, action) -> State, with State = mujoco_playground's State
(fields data, obs, reward, done, metrics, info) and `action_size`, actions in [-1, 1]."""

import jax
import jax.numpy as jnp
import numpy as np
from mujoco_playground._src.mjx_env import State


def _state(data, obs, reward=0.0, done=0.0):
    return State(data=data, obs=obs, reward=jnp.asarray(reward, jnp.float32),
                 done=jnp.asarray(done, jnp.float32), metrics={}, info={})


class GymnaxPendulum:
    """gymnax's Pendulum-v1 (torque in [-2, 2], 200-step time limit, never terminates) with
    actions rescaled from [-1, 1]. The time limit is left to the trainer's episode_length."""

    action_size = 1
    episode_length = 200

    def __init__(self):
        import gymnax

        self.env, self.params = gymnax.make("Pendulum-v1")

    def reset(self, rng):
        obs, s = self.env.reset_env(rng, self.params)
        return _state(s, obs)

    def step(self, state, action):
        obs, s, reward, _, _ = self.env.step_env(jax.random.PRNGKey(0), state.data,
                                                 2.0 * action, self.params)
        return _state(s, obs, reward)


class CounterEnv:
    """Deterministic: obs = [t, uid]; reward = t; terminates when t reaches `terminate_at`
    (never if 0). The uid from the reset key makes each reset distinguishable."""

    action_size = 2

    def __init__(self, terminate_at=0):
        self.terminate_at = terminate_at

    def reset(self, rng):
        uid = jax.random.uniform(rng)
        return _state({"t": jnp.asarray(0.0), "uid": uid}, jnp.stack([0.0, uid]))

    def step(self, state, action):
        t = state.data["t"] + 1.0
        done = (t == self.terminate_at) if self.terminate_at else False
        data = {"t": t, "uid": state.data["uid"]}
        return _state(data, jnp.stack([t, data["uid"]]), t, done)


class DictPointMass:
    """A 2-D point mass driven to the origin, with dict observations: the actor sees noisy
    position only ('state', 2 values), the critic sees position and velocity
    ('privileged_state', 4 values). Reward = -|position|."""

    action_size = 2
    episode_length = 50

    def reset(self, rng):
        pos = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0)
        data = {"pos": pos, "vel": jnp.zeros(2)}
        return _state(data, self._obs(data))

    def _obs(self, data):
        return {"state": data["pos"], "privileged_state": jnp.concatenate([data["pos"], data["vel"]])}

    def step(self, state, action):
        vel = 0.9 * state.data["vel"] + 0.1 * action
        pos = jnp.clip(state.data["pos"] + 0.1 * vel, -2.0, 2.0)
        data = {"pos": pos, "vel": vel}
        return _state(data, self._obs(data), -jnp.linalg.norm(pos))


class NaNRewardEnv(CounterEnv):
    """CounterEnv whose reward turns NaN from step `nan_from` of each episode on."""

    def __init__(self, nan_from=3):
        super().__init__()
        self.nan_from = nan_from

    def step(self, state, action):
        nxt = super().step(state, action)
        return nxt.replace(reward=jnp.where(nxt.data["t"] >= self.nan_from, jnp.nan, nxt.reward))


def pole_mass_randomizer(model, rng):
    """A toy domain randomiser with Playground's signature: scale the last body's (CartPole's
    pole's) mass by U(0.5, 2), one draw per key."""
    scale = jax.vmap(lambda k: jax.random.uniform(k, minval=0.5, maxval=2.0))(rng)
    mass = jax.vmap(lambda s: model.body_mass.at[-1].multiply(s))(scale)
    in_axes = jax.tree.map(lambda x: None, model).tree_replace({"body_mass": 0})
    return model.tree_replace({"body_mass": mass}), in_axes


def randomised_rollout(module, steps=20):
    """`rollout(model_seed)`: the last observations of 4 CartpoleBalance envs of module.VecEnv
    with pole_mass_randomizer, after `steps` equal actions from the same start states; only the
    key that draws the envs' models (VecEnv.reset's model_rng) changes between calls."""
    from mujoco_playground import registry

    cfg = registry.get_default_config("CartpoleBalance")
    cfg.impl = "jax"
    venv = module.VecEnv(registry.load("CartpoleBalance", config=cfg), 4, 1000,
                         randomizer=pole_mass_randomizer)
    reset, step = jax.jit(venv.reset), jax.jit(venv.step)

    def rollout(model_seed):
        state = reset(jax.random.PRNGKey(1), jax.random.PRNGKey(model_seed))
        for _ in range(steps):
            state, out = step(state, jnp.ones((4, 1)))
        return np.asarray(out.next_obs["actor"])
    return rollout


def randomised_model_keys(module, config, monkeypatch):
    """The model keys [seeds, envs] that `module` (pqn_playground or td3_playground) gives its
    randomised training envs: the initial TrainState of make_train(config), with
    pole_mass_randomizer standing in for the task's randomiser."""
    load = module.load_playground
    monkeypatch.setattr(module, "load_playground",
                        lambda *a: load(*a)[:2] + (pole_mass_randomizer,))
    if hasattr(module, "make_trainer"):
        init = module.make_trainer(config).init
    else:
        init = module.make_train(config).init
    return jax.jit(init)(config["seed"]).env_state.model_keys


def check_randomised_model_keys(module, make_config, monkeypatch):
    """module's randomised training envs: every env of every seed has its own model key, seed i's
    are those of the run labelled seed+i, and none is a key the seeds train from."""
    config = make_config("env=CartpoleBalance", "env.impl=jax", "seed=3", "num_seeds=2")
    keys = randomised_model_keys(module, config, monkeypatch)
    num_envs = config["alg"]["num_envs"]
    assert keys.shape[:2] == (2, num_envs)
    flat = key_set(keys.reshape(2 * num_envs, -1))
    assert len(flat) == 2 * num_envs
    assert not flat & key_set(training_keys(module, config))
    single = make_config("env=CartpoleBalance", "env.impl=jax", "seed=4", "num_seeds=1")
    np.testing.assert_array_equal(randomised_model_keys(module, single, monkeypatch)[0], keys[1])


def check_randomised_rollout(module):
    """module.VecEnv with a randomiser steps the models of the reset's model key: the same key
    gives identical states, another key other states."""
    rollout = randomised_rollout(module)
    a, b = rollout(0), rollout(5)
    assert a.shape[0] == 4 and np.isfinite(a).all() and np.isfinite(b).all()
    np.testing.assert_array_equal(a, rollout(0))
    assert np.abs(a - b).max() > 1e-4


def key_set(keys) -> set:
    """A batch of PRNG keys as a set of tuples (to test keys for overlap)."""
    return {tuple(x) for x in np.asarray(jax.random.key_data(keys))}


def training_keys(module, config):
    """Every key the seeds of `config` train from: PRNGKey(seed + i) and the keys it splits into
    for as many envs as there are (split(k, n)[i] does not depend on n)."""
    seeds = module.seed_keys(config["seed"], config["num_seeds"])
    return jnp.concatenate([seeds] + [jax.random.split(k, config["alg"]["num_envs"]) for k in seeds])
