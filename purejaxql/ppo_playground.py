"""Playground's own Brax PPO on MuJoCo Playground: the baseline pqn_playground.py is compared with.

This script does not implement PPO. It calls Brax's trainer (`brax.training.agents.ppo.train`)
with MuJoCo Playground's tuned per-task hyperparameters
(`mujoco_playground.config.{dm_control_suite,locomotion,manipulation}_params.brax_ppo_config`)
and Playground's training wrapper (`wrapper.wrap_for_brax_training`), as Playground's own
`learning/train_jax_ppo.py` does, and adds what the other scripts of this project have: a Hydra
config with command-line overrides (`ppo.<key>=...`), one-sentence config errors before anything
is compiled, a progress line, optional wandb, and the same run directory as pqn_playground.py
(config.yaml, metrics.csv with one row per evaluation point per seed, params_seed<N>.safetensors,
summary.json), written from Brax's `progress_fn`.

Brax's trainer takes one seed, so `num_seeds` seeds run one after another in a Python loop.

Brax 0.14.2 calls `jax.device_put_replicated`, which jax 0.10 removed; `install_jax_shims()`
puts back an implementation made of public APIs (only where the attribute is missing) before
training.

    python purejaxql/ppo_playground.py env=CheetahRun
    python purejaxql/ppo_playground.py env=WalkerRun num_seeds=3 ppo.num_timesteps=49152000
    python purejaxql/ppo_playground.py -m env=CheetahRun,HopperHop seed=0,1,2
"""

import csv
import functools
import inspect
import json
import math
import time
from pathlib import Path
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config" / "playground_ppo"


class ConfigError(ValueError):
    """A bad setting, reported in one sentence before anything is compiled."""


# ----------------------------------------------------------------------------------------------
# jax compatibility shims for Brax 0.14.2
# ----------------------------------------------------------------------------------------------
# Brax 0.14.2's PPO trainer (brax/training/agents/ppo/train.py) replicates its training state
# onto the local devices with `jax.device_put_replicated`, deprecated in jax 0.8.1 and removed
# from the public namespace in jax 0.10.0. Every other jax API on Brax's PPO path (checked by
# running it on jax 0.10.2, and by resolving every `jax.*` / `jnp.*` attribute in brax/training,
# brax/envs and Playground's wrapper) still exists, so this is the only shim.


REPLICATED_AXIS = "i"  # the axis name Brax's PPO pmaps over (ppo/train.py's _PMAP_AXIS_NAME)


def device_put_replicated(x, devices: Sequence):
    """`jax.device_put_replicated(x, devices)` with jax < 0.10's semantics, from public APIs.

    Every leaf of the pytree `x` is stacked len(devices) times along a new leading axis, copy i
    on devices[i]: a NamedSharding of that axis over a one-axis mesh of `devices`, the layout
    jax 0.8-0.9 gave it and what `jax.pmap` takes as a per-device input. One deliberate
    difference: jax named the mesh axis '_device_put_replicated', and since the mesh axis name
    is part of an array's type in jax >= 0.8, Brax's pmapped training epoch (whose outputs carry
    the axis 'i') then compiled twice, once for the replicated initial state and once for its
    own outputs. Naming the axis 'i' gives both the same type: one compilation.
    """
    if not isinstance(devices, Sequence) or not devices:
        raise ValueError("`devices` argument to `device_put_replicated must be a non-empty sequence.")
    devices = list(devices)
    mesh = jax.sharding.Mesh(np.array(devices), (REPLICATED_AXIS,))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(REPLICATED_AXIS))

    def put(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.stack([leaf] * len(devices)), sharding)

    return jax.tree.map(put, x)


def install_jax_shims() -> list[str]:
    """Add the jax APIs Brax 0.14.2 needs where this jax lacks them; returns the names added."""
    added = []
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = device_put_replicated
        added.append("jax.device_put_replicated")
    return added


# ----------------------------------------------------------------------------------------------
# Environments (the same handling as pqn_playground.py)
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


def task_domain(name: str) -> str:
    """The domain of Playground task `name`, after checking that the task exists."""
    domains = playground_domains()
    check_env_name(name, domains)
    return domains[name]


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
    env = registry.load(env_cfg["name"], config=cfg)
    if cfg.impl == "warp":  # MuJoCo Warp prints from inside kernels whenever the (deliberately
        # small) solver iteration budget of Playground's configs is used up: silence that.
        model = env.unwrapped._mjx_model
        quiet = model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=0))
        env.unwrapped._mjx_model = model.replace(opt=quiet)
    randomizer = registry.get_domain_randomizer(env_cfg["name"]) if env_cfg["randomize"] else None
    return env, randomizer


# ----------------------------------------------------------------------------------------------
# Hyperparameters: Playground's tuned values, Brax's defaults, command-line overrides
# ----------------------------------------------------------------------------------------------

PARAMS_MODULES = {"dm_control": "dm_control_suite_params", "locomotion": "locomotion_params",
                  "manipulation": "manipulation_params"}
POSITIVE_INTS = ("num_timesteps", "num_evals", "num_envs", "num_eval_envs", "episode_length",
                 "action_repeat", "unroll_length", "batch_size", "num_minibatches",
                 "num_updates_per_batch")


def playground_source(env_name: str, domain: str) -> str:
    return f"mujoco_playground.config.{PARAMS_MODULES[domain]}.brax_ppo_config({env_name!r})"


def playground_ppo_params(env_name: str, domain: str, impl: str | None = None) -> dict:
    """Playground's tuned Brax PPO hyperparameters for the task, as a plain dict."""
    import importlib

    module = importlib.import_module(f"mujoco_playground.config.{PARAMS_MODULES[domain]}")
    return module.brax_ppo_config(env_name, impl).to_dict()


def _brax_functions():
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    return ppo.train, ppo_networks.make_ppo_networks


def brax_defaults() -> dict:
    """Brax's own defaults: ppo.train's keyword defaults, network_factory from make_ppo_networks."""

    def defaults(fn):
        return {k: p.default for k, p in inspect.signature(fn).parameters.items()
                if p.default is not inspect.Parameter.empty}

    train, make_networks = _brax_functions()
    out = defaults(train)
    out["network_factory"] = defaults(make_networks)
    return out


def _plain(value):
    """Tuples (Playground's layer sizes) as lists, so the resolved config is plain YAML."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def resolve_ppo(config: dict, domain: str | None) -> tuple[dict, str, list[str]]:
    """The `ppo` hyperparameters to train with, every key filled in: a non-null value from the
    config (command line) wins, then Playground's tuned value for the task (`domain` None: no
    Playground task, e.g. a custom env), then Brax's default. Returns (ppo, source, overridden)."""
    requested = config.get("ppo") or {}
    brax = brax_defaults()
    if domain is None:
        tuned, source = {}, "brax defaults (not a Playground task)"
    else:
        tuned = playground_ppo_params(config["env"]["name"], domain, config["env"].get("impl"))
        source = playground_source(config["env"]["name"], domain)
    train, make_networks = _brax_functions()

    def merge(requested, tuned, defaults, valid, prefix):
        out, overridden = {}, []
        for key in dict.fromkeys([*requested, *tuned]):
            if key == "network_factory" and not prefix:
                continue
            if key not in valid:
                raise ConfigError(f"ppo.{prefix}{key} is not an argument of Brax's "
                                  f"{'make_ppo_networks' if prefix else 'ppo.train'}.")
            if requested.get(key) is not None:
                out[key] = requested[key]
                overridden.append(prefix + key)
            else:  # None: a required argument (num_timesteps) nobody set, caught by validate_ppo
                out[key] = tuned[key] if key in tuned else defaults.get(key)
        return out, overridden

    ppo, overridden = merge(requested, tuned, brax, inspect.signature(train).parameters, "")
    net, net_overridden = merge(requested.get("network_factory") or {},
                                tuned.get("network_factory") or {}, brax["network_factory"],
                                inspect.signature(make_networks).parameters, "network_factory.")
    overridden += net_overridden
    ppo["network_factory"] = net
    if ppo.get("num_timesteps") is not None:
        ppo["num_timesteps"] = int(float(ppo["num_timesteps"]))
    return _plain(ppo), source, overridden


def brax_schedule(ppo: dict) -> dict:
    """Env steps Brax will run: it rounds num_timesteps up to whole training steps per
    evaluation (and per env reset), see the loop in brax/training/agents/ppo/train.py."""
    per_training_step = (ppo["batch_size"] * ppo["unroll_length"] * ppo["num_minibatches"]
                         * ppo["action_repeat"])
    evals_after_init = max(ppo["num_evals"] - 1, 1)
    resets = max(ppo["num_resets_per_eval"], 1)
    steps_per_epoch = math.ceil(ppo["num_timesteps"] / (evals_after_init * per_training_step * resets))
    total = evals_after_init * resets * steps_per_epoch * per_training_step
    return dict(per_training_step=per_training_step, evals_after_init=evals_after_init,
                training_steps=evals_after_init * resets * steps_per_epoch, env_steps=total)


def validate(config: dict) -> None:
    """The settings outside `ppo`, checked before anything is loaded."""
    if not (isinstance(config["num_seeds"], int) and config["num_seeds"] > 0):
        raise ConfigError(f"num_seeds must be a positive integer, got {config['num_seeds']!r}.")
    if config["env"]["impl"] not in ("jax", "warp"):
        raise ConfigError(f"env.impl must be 'jax' or 'warp', got {config['env']['impl']!r}.")


def validate_ppo(ppo: dict, device_count: int = 1) -> None:
    """Fail fast, in one sentence, where Brax would assert or train nothing."""
    for key in POSITIVE_INTS:
        value = ppo.get(key)
        if not (isinstance(value, (int, float)) and value > 0 and float(value) == int(value)):
            raise ConfigError(f"ppo.{key} must be a positive integer, got {value!r}.")
    if not (isinstance(ppo["num_resets_per_eval"], int) and ppo["num_resets_per_eval"] >= 0):
        raise ConfigError(f"ppo.num_resets_per_eval must be a non-negative integer, got "
                          f"{ppo['num_resets_per_eval']!r}.")
    if (ppo["batch_size"] * ppo["num_minibatches"]) % ppo["num_envs"]:
        raise ConfigError(
            f"ppo.batch_size * ppo.num_minibatches = {ppo['batch_size'] * ppo['num_minibatches']} "
            f"is not divisible by ppo.num_envs = {ppo['num_envs']}; Brax needs whole unrolls per env."
        )
    if ppo["num_envs"] % device_count:
        raise ConfigError(f"ppo.num_envs = {ppo['num_envs']} is not divisible by the {device_count} "
                          f"devices Brax trains on; change it or set ppo.max_devices_per_host.")


# ----------------------------------------------------------------------------------------------
# Training: Brax's ppo.train with Playground's wrapper
# ----------------------------------------------------------------------------------------------


def make_train(config: dict, env=None, randomizer=None) -> tuple[Callable, dict]:
    """Return (`train(seed, progress_fn, params_fn) -> (make_policy, params, metrics)`, resolved
    ppo dict); Brax calls `params_fn(env_steps, make_policy, params)` before each evaluation.

    `train` is Brax's ppo.train with every hyperparameter bound. `env` replaces the Playground
    task (tests, custom tasks): a Playground/Brax-style env with reset(rng), step(state, action),
    observation_size and action_size whose states carry info/metrics through `state.replace`;
    its hyperparameters start from Brax's defaults (give ppo.episode_length).
    """
    validate(config)
    domain = task_domain(config["env"]["name"]) if env is None else None
    ppo, _, _ = resolve_ppo(config, domain)
    devices = ppo.get("max_devices_per_host") or jax.local_device_count()
    validate_ppo(ppo, min(devices, jax.local_device_count()) * jax.process_count())
    if env is None:
        env, randomizer = load_playground(config["env"], domain)
    install_jax_shims()
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train
    from mujoco_playground._src import wrapper

    kwargs = {k: v for k, v in ppo.items() if k != "network_factory"}
    net = {k: tuple(v) if isinstance(v, list) else v for k, v in ppo["network_factory"].items()}
    train = functools.partial(
        ppo_train.train, environment=env, **kwargs,
        network_factory=functools.partial(ppo_networks.make_ppo_networks, **net),
        wrap_env_fn=functools.partial(wrapper.wrap_for_brax_training,
                                      full_reset=config["env"]["full_reset"]),
        randomization_fn=randomizer,
    )

    def run_seed(seed: int, progress_fn: Callable, params_fn: Callable = lambda *args: None):
        return train(seed=int(seed), progress_fn=progress_fn, policy_params_fn=params_fn)

    return run_seed, ppo


# ----------------------------------------------------------------------------------------------
# Logging, run directory, main
# ----------------------------------------------------------------------------------------------

METRIC_FIELDS = ["seed", "update", "env_steps", "wall_time", "eval_return", "eval_return_std",
                 "eval_episode_length", "total_loss", "policy_loss", "v_loss", "entropy_loss",
                 "kl_mean", "lr", "train_sps", "obs_mean_absmax", "obs_std_max",
                 "value_param_norm"]
BRAX_KEYS = {"eval_return": "eval/episode_reward", "eval_return_std": "eval/episode_reward_std",
             "eval_episode_length": "eval/avg_episode_length",
             "total_loss": "training/total_loss", "policy_loss": "training/policy_loss",
             "v_loss": "training/v_loss", "entropy_loss": "training/entropy_loss",
             "kl_mean": "training/kl_mean", "lr": "training/learning_rate",
             "train_sps": "training/sps"}
FINITE_CHECKS = [("eval_return", "eval return"), ("total_loss", "PPO loss")]
DIAGNOSTICS = METRIC_FIELDS[-3:]


def param_diagnostics(params) -> dict:
    """From Brax's (observation normaliser, policy, value) parameters: the largest |running mean|
    and running std of any observation entry, and the value network's global L2 norm. A physics
    blow-up shows in the first two; a diverging value network only in the third."""
    normalizer, _, value = params
    leaves = lambda tree: [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(tree)]
    return dict(obs_mean_absmax=max(float(np.abs(x).max()) for x in leaves(normalizer.mean)),
                obs_std_max=max(float(x.max()) for x in leaves(normalizer.std)),
                value_param_norm=float(np.sqrt(sum((x ** 2).sum() for x in leaves(value)))))


def count(n: float) -> str:
    for unit, size in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= size:
            return f"{n / size:.2f}{unit}"
    return f"{n:.0f}"


class CompileClock:
    """Seconds JAX spends tracing, lowering and compiling, from jax.monitoring's time spans
    (overlapping spans merged). Brax compiles inside ppo.train, so the wall-clock logged is
    the elapsed time minus this: the same 'training time, compilation excluded' that
    pqn_playground.py logs after compiling ahead of time."""

    EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
              "/jax/core/compile/jaxpr_to_mlir_module_duration",
              "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        self.spans = []
        jax.monitoring.register_event_time_span_listener(self._listen)

    def _listen(self, event, start, end, **_):
        if event in self.EVENTS:
            self.spans.append((start, end))

    def seconds(self, t0: float, t1: float) -> float:
        total, reach = 0.0, t0
        for start, end in sorted(self.spans):
            start, end = max(start, reach), min(end, t1)
            if end > start:
                total += end - start
                reach = end
        return total

    def close(self):
        jax.monitoring.unregister_event_time_span_listener(self._listen)


class RunLogger:
    """Brax progress_fn: writes one metrics row per evaluation point, prints a progress line,
    logs to wandb if enabled, and stops the run on NaN/Inf after saving what was logged.
    `params_fn`, Brax's policy_params_fn, adds param_diagnostics to the row of the evaluation
    that follows it (Brax calls it after the evaluation before training, so that row has none)."""

    def __init__(self, config, schedule, run_dir: Path | None, wandb_run=None, print_fn=print):
        self.config, self.schedule, self.wandb, self.print = config, schedule, wandb_run, print_fn
        self.path = None if run_dir is None else Path(run_dir) / "metrics.csv"
        self.rows, self.seed, self.index, self.t0 = [], None, 0, None
        self.diagnostics = None  # (env steps, param_diagnostics) from the last params_fn call
        self.clock = CompileClock()
        if self.path is not None:
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(METRIC_FIELDS)

    def start(self, seed: int, index: int):
        self.seed, self.index, self.t0 = int(seed), index, time.time()
        self.diagnostics = None

    def params_fn(self, env_steps, make_policy, params):
        self.diagnostics = (int(env_steps), param_diagnostics(params))

    def times(self) -> tuple[float, float]:
        """(training seconds, compile seconds) of the current seed so far."""
        now = time.time()
        compile_s = self.clock.seconds(self.t0, now)
        return now - self.t0 - compile_s, compile_s

    def __call__(self, env_steps, metrics):
        env_steps = int(env_steps)
        elapsed, _ = self.times()
        row = dict(seed=self.seed, update=env_steps // self.schedule["per_training_step"],
                   env_steps=env_steps, wall_time=elapsed)
        for field, key in BRAX_KEYS.items():
            row[field] = float(np.asarray(metrics[key])) if key in metrics else float("nan")
        steps, values = self.diagnostics or (None, {})
        row.update({k: values[k] if steps == env_steps else float("nan") for k in DIAGNOSTICS})
        self.rows.append(row)
        if self.path is not None:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, METRIC_FIELDS).writerow(row)
        if self.wandb is not None:
            self.wandb.log({k: v for k, v in row.items() if k != "update"})
        total, n = self.schedule["env_steps"], self.config["num_seeds"]
        sps = env_steps / max(elapsed, 1e-9)
        remaining = (total - env_steps) + (n - self.index - 1) * total  # this seed and the next
        eta = f"{remaining / sps:.0f}s" if env_steps else "?"
        self.print(
            f"[{self.config['env']['name']}] seed {self.seed} ({self.index + 1}/{n}) | "
            f"{count(env_steps)}/{count(total)} env steps ({100 * env_steps / total:.0f}%) | "
            f"{sps:,.0f} steps/s | eval return {row['eval_return']:.1f} ± "
            f"{row['eval_return_std']:.1f} (std over {self.config['ppo']['num_eval_envs']} episodes) | "
            f"elapsed {elapsed:.0f}s, compilation excluded | ETA {eta}"
        )
        for field, name in FINITE_CHECKS:
            if field == "total_loss" and env_steps == 0:  # the evaluation before training
                continue
            if not math.isfinite(row[field]):
                raise FloatingPointError(
                    f"Training diverged: the {name} became NaN/Inf by env step {env_steps} "
                    f"(seed {self.seed}); metrics so far are in {self.path or 'memory'}. "
                    f"Try a lower ppo.learning_rate or a smaller ppo.reward_scaling."
                )


def flat_arrays(tree, prefix: str) -> dict:
    """Pytree leaves as contiguous NumPy arrays named prefix/key/key/..."""

    def name(entry):
        for attr in ("key", "name", "idx"):
            if hasattr(entry, attr):
                return str(getattr(entry, attr))
        return str(entry)

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {"/".join([prefix, *map(name, path)]): np.ascontiguousarray(np.asarray(leaf))
            for path, leaf in leaves}


def save_params(params, path: Path) -> Path:
    """Brax's (observation normaliser, policy, value) parameters in one safetensors file."""
    from safetensors.numpy import save_file

    normalizer, policy, value = params
    tensors = {**flat_arrays(normalizer, "obs_norm"), **flat_arrays(policy, "policy"),
               **flat_arrays(value, "value")}
    save_file(tensors, str(path))
    return path


def plot_run(run_dir: Path) -> Path:
    """learning_curve.png: eval return vs env steps and vs wall-clock, each seed and the mean."""
    from matplotlib.figure import Figure

    run_dir = Path(run_dir)
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    seeds = sorted({r["seed"] for r in rows})
    steps = sorted({r["env_steps"] for r in rows})
    table = {(r["seed"], r["env_steps"]): r for r in rows}
    fig = Figure(figsize=(11, 4), layout="constrained")
    for ax, x_key, label in zip(fig.subplots(1, 2), ("env_steps", "wall_time"),
                                ("env steps (per seed)", "wall-clock seconds")):
        for seed in seeds:
            mine = [table[(seed, s)] for s in steps if (seed, s) in table]
            ax.plot([r[x_key] for r in mine], [r["eval_return"] for r in mine], lw=0.8,
                    alpha=0.5, label=f"seed {seed:.0f}")
        full = [s for s in steps if all((seed, s) in table for seed in seeds)]
        ax.plot([np.mean([table[(seed, s)][x_key] for seed in seeds]) for s in full],
                [np.mean([table[(seed, s)]["eval_return"] for seed in seeds]) for s in full],
                color="black", lw=2, label="mean")
        ax.set(xlabel=label, ylabel="eval return")
        ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    import yaml

    config = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    policy = "deterministic" if (config.get("ppo") or {}).get("deterministic_eval") else "stochastic"
    fig.suptitle(f"{config.get('env', {}).get('name', run_dir.name)}: Brax PPO, {policy} "
                 f"policy, {len(seeds)} seed(s)")
    path = run_dir / "learning_curve.png"
    fig.savefig(path, dpi=110)
    return path


def run(config: dict, run_dir: Path, env=None, randomizer=None) -> dict:
    """Train `num_seeds` seeds one after another; write config.yaml, metrics.csv, params,
    summary.json and learning_curve.png into run_dir. `env` replaces the Playground task (see
    make_train)."""
    import yaml

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    validate(config)
    domain = task_domain(config["env"]["name"]) if env is None else None
    ppo, source, overridden = resolve_ppo(config, domain)
    config = {**config, "ppo": ppo, "ppo_source": source, "ppo_overridden": overridden}
    train, _ = make_train(config, env, randomizer)
    schedule = brax_schedule(ppo)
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
                               name=f"ppo_{config['env']['name']}_s{config['seed']}")
    jax.config.update("jax_default_matmul_precision", config["matmul_precision"])
    if schedule["env_steps"] != ppo["num_timesteps"]:
        print(f"Brax rounds ppo.num_timesteps = {ppo['num_timesteps']} up to "
              f"{schedule['env_steps']} env steps per seed ({schedule['training_steps']} training "
              f"steps of {schedule['per_training_step']}, {schedule['evals_after_init']} "
              f"evaluations after the first).")
    print(f"Brax PPO, hyperparameters from {source}"
          + (f", overridden: {', '.join(overridden)}" if overridden else "") + f"; "
          f"{config['num_seeds']} seed(s) one after another.")
    logger = RunLogger(config, schedule, run_dir, wandb_run)
    seeds = [config["seed"] + i for i in range(config["num_seeds"])]
    train_seconds, compile_seconds = [], []
    try:
        for i, seed in enumerate(seeds):
            logger.start(seed, i)
            try:
                _, params, _ = train(seed, logger, logger.params_fn)
            except FloatingPointError as e:
                raise SystemExit(str(e)) from None
            t, c = logger.times()
            train_seconds.append(t)
            compile_seconds.append(c)
            save_params(params, run_dir / f"params_seed{seed}.safetensors")
    finally:
        logger.clock.close()
    last = [[r for r in logger.rows if r["seed"] == s][-1] for s in seeds]
    finals = np.array([r["eval_return"] for r in last])
    env_steps = int(last[0]["env_steps"])
    wall = float(sum(train_seconds))
    summary = dict(algorithm=config["algorithm"], env=config["env"]["name"], seeds=seeds,
                   final_eval_return=finals.tolist(), final_eval_mean=float(finals.mean()),
                   final_eval_std=float(finals.std()), env_steps=env_steps,
                   train_seconds=wall, compile_seconds=float(sum(compile_seconds)),
                   train_seconds_per_seed=train_seconds,
                   steps_per_second=env_steps * len(seeds) / max(wall, 1e-9),
                   device=str(jax.devices()[0].device_kind), backend=jax.default_backend(),
                   hyperparameters=source)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_run(run_dir)
    print(f"Final eval return {summary['final_eval_mean']:.1f} ± {summary['final_eval_std']:.1f} "
          f"({len(finals)} seed(s)) after {wall:.0f}s of training; outputs in {run_dir}")
    if wandb_run is not None:
        wandb_run.summary.update(summary)
        wandb_run.finish()
    return summary


def config_from_hydra(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="ppo_playground")
    def main(cfg):
        import logging

        logging.getLogger("jax").setLevel(logging.WARNING)
        logging.getLogger("absl").setLevel(logging.WARNING)  # Brax logs every metrics dict at INFO
        config = config_from_hydra(cfg)
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        config["run_dir"] = str(run_dir)
        try:
            run(config, run_dir)
        except ConfigError as e:
            raise SystemExit(str(e)) from None

    main()
