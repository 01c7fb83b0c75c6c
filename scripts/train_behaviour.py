"""The online training loop shared by train_avoidance.py and train_goal_seeking.py (spec §7-8).

One flat loop, CleanRL style, built on TorchRL pieces:

    GymEnv -> Collector(frames_per_batch=1) -> policy = QValueActor(OSELMQNet) + BoltzmannModule
           -> updater.step(batch)   (RNQL: OSELMUpdater; BPQL: DQNLoss + SGD, via make_bpql)
           -> every K steps a frozen greedy check (the stop rule) on the lean numpy path

Training time counts the loop (collection and learning) and not the greedy checks (spec §8).
A behaviour is a `BehaviourTask`: which environment, which starts, and what counts as success.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import sys
import time
import typing
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
import torch
import yaml
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from torchrl.modules import QValueActor
from tqdm.auto import tqdm

import rnql_envs  # noqa: F401  (registers the RNQL/* ids)
from torchrl_rnql import BoltzmannModule, OSELMQNet, OSELMUpdater, RNQLLoss, make_bpql
from torchrl_rnql.evaluation import GreedyQPolicy, Rollout, greedy_rollout


@dataclasses.dataclass
class TrainConfig:
    """Options of one behaviour-module training run. Every field is a command-line flag
    (``--num-hidden 30``) and a key of a ``--config`` YAML file."""

    algo: str = "rnql"
    """rnql (OS-ELM output weights, closed form) or bpql (every weight by backpropagation, spec §5)"""
    init: str = "lsqi"
    """RNQL initialisation: lsqi (the paper's, eq. 13) or original (OS-ELM's pseudo-inverse)"""
    seed: int = 0
    """seed of the hidden weights, the exploration and the environment"""
    world: str = ""
    """world name or file ('' = the task's default: simple for avoidance, open for goal-seeking)"""
    num_hidden: int = 50
    """L, hidden nodes"""
    activation: str = "sigmoid"
    """hidden nodes: sigmoid (additive), tanh or rbf"""
    hidden_scale: float = 1.0
    """spread of the random hidden weights: a_i, b_i ~ U[-s, s]"""
    init_samples: int = 100
    """N0, random-action transitions of the initialisation phase (RNQL)"""
    alpha: float = 1.0
    """LSQI bound on ||beta||_F (eq. 13)"""
    eta: float = 1.0
    """learning rate of the Q-value update (eq. 14)"""
    gamma: float = 0.9
    """discount factor"""
    forgetting: float = 1.0
    """RLS forgetting factor (1 = plain OS-ELM, the paper)"""
    covariance: str = "per_action"
    """RNQL: one P per action (per_action, spec §3 option; the default: it converges far more often,
    see docs/results.md) or one P for all actions (shared, plain OS-ELM as in the paper)"""
    lr: float = 0.1
    """BPQL SGD learning rate on 0.5 (Q_new - Q)^2 (spec §5 tunes it on {0.05, 0.1, 0.3})"""
    temperature: float = 1.0
    """Boltzmann T0 (eq. 19-20)"""
    temperature_min: float = 0.02
    """Boltzmann floor"""
    temperature_decay: float = 0.999
    """Boltzmann decay per step"""
    check_every: int = 250
    """K: learning steps between greedy checks of the stop rule"""
    success_steps: int = 50_000
    """avoidance: collision-free greedy steps that end training; goal-seeking: the step cap of a check"""
    max_train_steps: int = 20_000
    """give up after this many learning steps (the run is then reported as not converged)"""
    max_episode_steps: int = 1000
    """training episodes are truncated after this many steps"""
    logdir: str = "runs"
    """TensorBoard directory ('' = no logging)"""
    checkpoint: str = ""
    """where to save the trained module ('' = checkpoints/<task>_<algo>_<init>_seed<seed>.pt)"""
    progress: bool = True
    """show a tqdm progress bar"""


@dataclasses.dataclass
class BehaviourTask:
    """What one behaviour module learns: its environment, starts and stop rule (spec §8)."""

    name: str
    env_id: str
    default_world: str
    train_start: Any
    """start of training episodes: 'random' or a named start of the world"""
    check_start: Any
    """start of the greedy checks"""
    succeeded: Callable[[Rollout, TrainConfig], bool]
    """the stop rule applied to a greedy check"""
    make_until: Optional[Callable[[], Callable[[dict], bool]]] = None
    """a fresh extra end condition for each greedy run (see greedy_rollout's ``until``)"""
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    """environment options of training, checks and tests"""

    def greedy(self, env, policy, max_steps: int, **kwargs) -> Rollout:
        """A greedy run of ``policy`` on ``env`` with this task's end conditions."""
        until = self.make_until() if self.make_until is not None else None
        return greedy_rollout(env, policy, max_steps=max_steps, until=until, **kwargs)


@dataclasses.dataclass
class TrainResult:
    converged: bool
    train_steps: int
    train_time_s: float
    check_time_s: float
    checks: int
    collisions: int
    episodes: int
    lsqi_lambda: float
    checkpoint: str
    net: OSELMQNet
    config: TrainConfig


# --------------------------------------------------------------------------------------- options
def parse_config(argv=None, *, description: str = "") -> TrainConfig:
    """Build a TrainConfig from ``--config file.yaml`` and flags (flags win). Unknown keys are errors."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--config", type=pathlib.Path, help="YAML file of TrainConfig fields")
    hints = typing.get_type_hints(TrainConfig)
    for field in dataclasses.fields(TrainConfig):
        flag = "--" + field.name.replace("_", "-")
        kind = hints[field.name]
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None)
        else:
            parser.add_argument(flag, type=kind, default=None, metavar=kind.__name__.upper())
    args = parser.parse_args(argv)
    values = {}
    if args.config is not None:
        values.update(load_config_file(args.config))
    values.update({k: v for k, v in vars(args).items() if k != "config" and v is not None})
    return make_config(**values)


def load_config_file(path: pathlib.Path) -> dict:
    try:
        data = yaml.safe_load(pathlib.Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f"cannot read config file {path}: {err}") from err
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a mapping of TrainConfig fields")
    return data


def make_config(**values) -> TrainConfig:
    """A validated TrainConfig; an unknown key or an invalid value raises ValueError naming it."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown config keys {unknown}; valid keys are {sorted(names)}")
    cfg = TrainConfig(**values)
    if cfg.algo not in ("rnql", "bpql"):
        raise ValueError(f"algo must be 'rnql' or 'bpql', got {cfg.algo!r}")
    if cfg.init not in ("lsqi", "original"):
        raise ValueError(f"init must be 'lsqi' or 'original', got {cfg.init!r}")
    if cfg.covariance not in ("shared", "per_action"):
        raise ValueError(f"covariance must be 'shared' or 'per_action', got {cfg.covariance!r}")
    if cfg.activation not in ("sigmoid", "tanh", "rbf"):
        raise ValueError(f"activation must be sigmoid, tanh or rbf, got {cfg.activation!r}")
    for name in ("num_hidden", "init_samples", "check_every", "success_steps", "max_train_steps", "max_episode_steps"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if not 0 < cfg.gamma < 1:
        raise ValueError(f"gamma must be in (0, 1), got {cfg.gamma}")
    for name in ("alpha", "lr", "temperature", "temperature_min", "hidden_scale"):
        if not (getattr(cfg, name) > 0 and math.isfinite(getattr(cfg, name))):
            raise ValueError(f"{name} must be a positive number, got {getattr(cfg, name)}")
    return cfg


# ----------------------------------------------------------------------------------------- loop
def make_check_env(task: BehaviourTask, world: str, start=None, **env_kwargs) -> gym.Env:
    """The environment of the greedy checks and tests, without wrappers (the lean path)."""
    kwargs = {**task.env_kwargs, **env_kwargs}
    return gym.make(task.env_id, world=world, start=task.check_start if start is None else start, **kwargs).unwrapped


def train(cfg: TrainConfig, task: BehaviourTask, *, env_kwargs: Optional[dict] = None) -> TrainResult:
    """Train one behaviour module online until the stop rule holds or ``max_train_steps`` pass."""
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    world = cfg.world or task.default_world
    env_kwargs = {**task.env_kwargs, **(env_kwargs or {})}
    env = GymEnv(
        task.env_id,
        world=world,
        start=task.train_start,
        max_episode_steps=cfg.max_episode_steps,
        categorical_action_encoding=True,
        **env_kwargs,
    )
    env.set_seed(cfg.seed)
    check_env = make_check_env(task, world, **env_kwargs)
    n_obs = env.observation_spec["observation"].shape[-1]
    n_actions = env.action_spec.space.n

    net = OSELMQNet(n_obs, n_actions, cfg.num_hidden, activation=cfg.activation, seed=cfg.seed,
                    trainable_hidden=cfg.algo == "bpql", hidden_scale=cfg.hidden_scale)
    actor = QValueActor(net, spec=env.action_spec, in_keys=["observation"])
    exploration = BoltzmannModule(env.action_spec, temperature=cfg.temperature,
                                  temperature_min=cfg.temperature_min, decay=cfg.temperature_decay)
    policy = TensorDictSequential(actor, exploration)
    if cfg.algo == "rnql":
        loss = RNQLLoss(actor, action_space=env.action_spec)
        updater = OSELMUpdater(loss, init=cfg.init, init_samples=cfg.init_samples, alpha=cfg.alpha,
                               eta=cfg.eta, forgetting=cfg.forgetting, chunk_size=1, covariance=cfg.covariance)
    else:
        loss, updater = make_bpql(actor, lr=cfg.lr, action_space=env.action_spec)
    loss.make_value_estimator(gamma=cfg.gamma)

    logger = None
    run_name = f"{task.name}_{cfg.algo}_{cfg.init}_seed{cfg.seed}"
    if cfg.logdir:
        from torchrl.record.loggers import get_logger

        logger = get_logger("tensorboard", logger_name=cfg.logdir, experiment_name=run_name)
        logger.log_hparams({k: v for k, v in dataclasses.asdict(cfg).items() if not isinstance(v, bool)})

    collector = Collector(env, policy, frames_per_batch=1, total_frames=cfg.max_train_steps,
                          auto_register_policy_transforms=False)
    bar = tqdm(total=cfg.max_train_steps, desc=run_name, disable=not cfg.progress, mininterval=0.5)
    steps = collisions = episodes = checks = 0
    episode_return = 0.0
    check_time = 0.0
    converged = False
    metrics = {}
    t_start = time.perf_counter()
    t_window, steps_window = t_start, 0
    for batch in collector:
        metrics = updater.step(batch)
        exploration.step(1)
        steps += 1
        nxt = batch["next"]
        episode_return += float(nxt["reward"].sum())
        if bool(nxt["done"].any()):
            episodes += 1
            if bool(nxt["terminated"].any()) and task.name == "avoidance":
                collisions += 1
            if logger is not None:
                logger.log_scalar("charts/episodic_return", episode_return, step=steps)
            episode_return = 0.0
        if logger is not None and steps % 100 == 0:
            now = time.perf_counter()
            logger.log_scalar("charts/SPS", (steps - steps_window) / max(now - t_window, 1e-9), step=steps)
            t_window, steps_window = now, steps
            logger.log_scalar("losses/td_loss", float(metrics["td_loss"]), step=steps)
            if "q_values" in metrics.keys():
                logger.log_scalar("losses/q_values", float(metrics["q_values"]), step=steps)
            if "trace_P" in metrics.keys():
                logger.log_scalar("rnql/lsqi_lambda", float(metrics["lsqi_lambda"]), step=steps)
                logger.log_scalar("rnql/trace_P", float(metrics["trace_P"]), step=steps)
            logger.log_scalar("charts/temperature", exploration.temperature, step=steps)
            logger.log_scalar("charts/collisions", collisions, step=steps)
        learning = cfg.algo == "bpql" or updater.initialized
        if learning and steps % cfg.check_every == 0:
            t_check = time.perf_counter()
            rollout = task.greedy(check_env, GreedyQPolicy(net), cfg.success_steps)
            check_time += time.perf_counter() - t_check
            checks += 1
            if logger is not None:
                logger.log_scalar("charts/greedy_check_steps", rollout.steps, step=steps)
            bar.set_postfix(T=f"{exploration.temperature:.3f}", check=rollout.steps, collisions=collisions, refresh=False)
            if task.succeeded(rollout, cfg):
                converged = True
                break
        bar.update(1)
    train_time = time.perf_counter() - t_start - check_time
    bar.close()
    collector.shutdown()
    env.close()
    lam = float(metrics["lsqi_lambda"]) if "lsqi_lambda" in metrics.keys() else 0.0
    if logger is not None:
        logger.log_scalar("charts/converged", float(converged), step=steps)

    path = cfg.checkpoint or f"checkpoints/{run_name}.pt"
    save_module(path, net, cfg, task, train_steps=steps, converged=converged)
    return TrainResult(converged=converged, train_steps=steps, train_time_s=train_time, check_time_s=check_time,
                       checks=checks, collisions=collisions, episodes=episodes, lsqi_lambda=lam,
                       checkpoint=str(path), net=net, config=cfg)


# ---------------------------------------------------------------------------------- checkpoints
def save_module(path, net: OSELMQNet, cfg: TrainConfig, task: BehaviourTask, **extra) -> None:
    """Save a trained behaviour module: its weights and what rebuilds it (a few KB)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        "task": task.name,
        "net_kwargs": dict(in_features=net.in_features, num_actions=net.num_actions, num_hidden=net.num_hidden,
                           activation=net.hidden.activation, trainable_hidden=cfg.algo == "bpql"),
        "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
        "config": dataclasses.asdict(cfg),
        **extra,
    }, path)


def load_module(path) -> tuple[OSELMQNet, dict]:
    """Rebuild a module saved by :func:`save_module`; returns ``(net, checkpoint_dict)``."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("task", "net_kwargs", "state_dict"):
        if key not in ckpt:
            raise ValueError(f"{path} is not a behaviour-module checkpoint (missing {key!r})")
    net = OSELMQNet(**ckpt["net_kwargs"])
    net.load_state_dict(ckpt["state_dict"])
    return net, ckpt


def report(result: TrainResult, out=sys.stdout) -> None:
    status = "converged" if result.converged else "did NOT converge"
    print(f"{result.config.algo}/{result.config.init} seed {result.config.seed}: {status} after "
          f"{result.train_steps} learning steps, {result.train_time_s:.1f} s of training "
          f"(+{result.check_time_s:.1f} s in {result.checks} greedy checks), {result.collisions} collisions; "
          f"checkpoint {result.checkpoint}", file=out)
