import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))


def compose(config_name="pqn_playground", overrides=()):
    """The script's Hydra config, composed exactly as the command line would, as a plain dict."""
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    # pqn_playground's config groups (env/, alg/) live in their own folder
    config_dir = ROOT / "config" / ("playground" if config_name == "pqn_playground" else "")
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        cfg = hydra_compose(config_name=config_name, overrides=list(overrides))
    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("hydra", None)
    return config


def atari_step_rollout(pqn_atari, config, steps, seed=0):
    """pqn_atari's make_env_step outputs over `steps` steps of uniformly random actions, jitted
    (an in-jit interface: where config's resolves to host, the callback), on a fresh pool of
    config's envs: (obs, reward, terminated, truncated, raw, game over) as
    NumPy arrays [steps, envs, ...]."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    info = pqn_atari.env_info(config)
    if pqn_atari.env_interface(config, info.backend) == "host":  # GPUs: the in-jit callback
        config = {**config, "env_interface": "callback"}
    env = pqn_atari.make_pool(config, info)
    handle, step = pqn_atari.make_env_step(env, config, info)
    env.reset()
    n = config["num_seeds"] * config["alg"]["num_envs"]

    @jax.jit
    def roll(handle, rng):
        def body(h, key):
            return step(h, jax.random.randint(key, (n,), 0, info.num_actions))
        return jax.lax.scan(body, handle, jax.random.split(rng, steps))[1]

    return jax.tree.map(np.asarray, roll(jnp.asarray(handle), jax.random.PRNGKey(seed)))


class FakeWandb:
    """Stands in for the wandb module: records every init's arguments and logged steps."""

    def __init__(self):
        self.inits, self.steps = [], []

    def init(self, **kwargs):
        self.inits.append(kwargs)
        fake = self

        class Run:
            summary = {}

            def log(self, data, step):
                fake.steps.append(step)

            def finish(self):
                pass
        return Run()


SMALL = ["alg.num_envs=16", "alg.num_steps=8", "alg.num_minibatches=4", "alg.num_epochs=1",
         "alg.actor_hidden=[32,32]", "alg.critic_hidden=[64,64]", "alg.num_eval_envs=8"]


@pytest.fixture
def small_config():
    def make(*overrides):
        return compose(overrides=SMALL + list(overrides))

    return make


@pytest.fixture(scope="module")
def compilation_cache(tmp_path_factory):
    """For modules whose runs compile the same programs (pytestmark = usefixtures): the later
    runs take them from a persistent cache in a temporary folder, reset afterwards."""
    import jax
    from jax._src import compilation_cache

    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
            "jax_persistent_cache_min_entry_size_bytes")
    old = {k: getattr(jax.config, k) for k in keys}
    for k, v in zip(keys, (str(tmp_path_factory.mktemp("jax_cache")), 0, -1)):
        jax.config.update(k, v)
    compilation_cache.reset_cache()
    yield
    for k, v in old.items():
        jax.config.update(k, v)
    compilation_cache.reset_cache()


# Module fixtures that train or compile a run once for several tests. pytest-xdist (`-n 2`)
# builds a module fixture on every worker that gets one of its tests, so the tests sharing one
# are kept on one worker (`--dist loadgroup` in pyproject.toml).
SHARED_FIXTURES = ("minatar_runs", "minatar_more_runs", "playground_runs", "playground_more_runs",
                   "tiny_train", "full_run", "resumed")


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the marks
def pytest_collection_modifyitems(items):
    for item in items:
        for name in SHARED_FIXTURES:
            if name in getattr(item, "fixturenames", ()):
                item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}.{name}"))
