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


SMALL = ["alg.num_envs=16", "alg.num_steps=8", "alg.num_minibatches=4", "alg.num_epochs=1",
         "alg.actor_hidden=[32,32]", "alg.critic_hidden=[64,64]", "alg.num_eval_envs=8"]


@pytest.fixture
def small_config():
    def make(*overrides):
        return compose(overrides=SMALL + list(overrides))

    return make
