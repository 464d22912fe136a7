"""The MinAtar scripts (PQN, Double DQN, PPO) trace their matmuls and convolutions at the
config's matmul_precision, whatever the global precision where make_train is traced."""

import jax
import pytest
import test_dqn_minatar
import test_ppo_minatar
import test_pqn_minatar

from purejaxql import dqn_minatar, ppo_minatar, pqn_minatar

SCRIPTS = {"pqn": (pqn_minatar, test_pqn_minatar.config_of),
           "dqn": (dqn_minatar, test_dqn_minatar.config_of),
           "ppo": (ppo_minatar, test_ppo_minatar.config_of)}


@pytest.mark.parametrize("precision", ["highest", "default"])
@pytest.mark.parametrize("script", SCRIPTS)
def test_make_train_applies_the_configs_matmul_precision_wherever_it_is_traced(script, precision):
    module, config_of = SCRIPTS[script]
    config = config_of(f"matmul_precision={precision}")
    # traced under the opposite global precision: the config's must win either way
    with jax.default_matmul_precision("default" if precision == "highest" else "highest"):
        text = jax.jit(module.make_train(config)).lower(config["seed"]).as_text()
    ops = [line for line in text.splitlines() if "dot_general" in line or "convolution" in line]
    p = precision.upper()  # dot_general and convolution print it differently
    assert ops and all(f"precision = [{p}, {p}]" in op or
                       f"precision_config = [#stablehlo<precision {p}>, #stablehlo<precision {p}>]"
                       in op for op in ops), ops[:3]
