"""The online training loop of one behaviour module (``rnql-train``; docs/experiments.md).

One flat loop, CleanRL style, built on TorchRL pieces::

    GymEnv -> Collector(frames_per_batch=1) -> policy = QValueActor + BoltzmannModule (eq. 19-20)
           -> learner.updater.step(batch)   (RNQL: OSELMUpdater; BPQL: DQNLoss + SGD)
           -> every K steps a frozen greedy check (the stop rule) on the lean numpy path

Training time counts the loop (collection and learning), not the greedy checks.
"""
from __future__ import annotations

import dataclasses
import pathlib
import sys
import time
from typing import Optional

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from tqdm.auto import tqdm

from torchrl_rnql.evaluation import GreedyQPolicy
from torchrl_rnql.experiments.behaviours import TASKS, BehaviourTask, make_check_env
from torchrl_rnql.experiments.checkpoints import save_module
from torchrl_rnql.experiments.config import TrainConfig
from torchrl_rnql.exploration import BoltzmannModule
from torchrl_rnql.learners import make_learner
from torchrl_rnql.modules import OSELMQNet

__all__ = ["TrainResult", "report", "train"]


@dataclasses.dataclass
class TrainResult:
    """What a training run did: whether it converged, how long it took, and where its module is."""

    converged: bool
    train_steps: int
    train_time_s: float
    check_time_s: float
    checks: int
    collisions: int
    episodes: int
    lsqi_lambda: float
    checkpoint: str
    tensorboard: str
    net: OSELMQNet
    config: TrainConfig


def train(cfg: TrainConfig, out="outputs/train", *, task: Optional[BehaviourTask] = None,
          env_kwargs: Optional[dict] = None) -> TrainResult:
    """Train one behaviour module online until the stop rule holds or ``cfg.max_train_steps`` pass.

    Writes ``<out>/<run_name>.pt`` (the module) and, with ``cfg.tensorboard``,
    ``<out>/tensorboard/<run_name>/``. ``task`` overrides ``cfg.task`` (for custom tasks).
    """
    task = task or TASKS[cfg.task]
    out = pathlib.Path(out)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    world = cfg.world or task.default_world
    env_kwargs = {**task.env_kwargs, **(env_kwargs or {})}
    env = GymEnv(task.env_id, world=world, start=task.train_start, max_episode_steps=cfg.max_episode_steps,
                 categorical_action_encoding=True, **env_kwargs)
    env.set_seed(cfg.seed)
    check_env = make_check_env(task, world, **env_kwargs)
    n_obs = env.observation_spec["observation"].shape[-1]

    # The paper's setting: bootstrap from the online network (no target copy), one row at a time.
    learner = make_learner(
        cfg.algo, n_obs, env.action_spec, num_hidden=cfg.num_hidden, activation=cfg.activation,
        hidden_scale=cfg.hidden_scale, seed=cfg.seed, gamma=cfg.gamma, delay_value=False, init=cfg.init,
        init_samples=cfg.init_samples, alpha=cfg.alpha, eta=cfg.eta, forgetting=cfg.forgetting,
        covariance=cfg.covariance, chunk_size=1, lr=cfg.lr,
    )
    net, updater = learner.net, learner.updater
    exploration = BoltzmannModule(env.action_spec, temperature=cfg.temperature,
                                  temperature_min=cfg.temperature_min, decay=cfg.temperature_decay)
    policy = TensorDictSequential(learner.actor, exploration)

    run_name = cfg.run_name
    logger = None
    tb_dir = ""
    if cfg.tensorboard:
        from torchrl.record.loggers import get_logger

        tb_dir = str(out / "tensorboard")
        logger = get_logger("tensorboard", logger_name=tb_dir, experiment_name=run_name)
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
        if learner.ready and steps % cfg.check_every == 0:
            t_check = time.perf_counter()
            rollout = task.greedy(check_env, GreedyQPolicy(net), cfg.success_steps)
            check_time += time.perf_counter() - t_check
            checks += 1
            if logger is not None:
                logger.log_scalar("charts/greedy_check_steps", rollout.steps, step=steps)
            bar.set_postfix(T=f"{exploration.temperature:.3f}", check=rollout.steps, collisions=collisions,
                            refresh=False)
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
        logger.experiment.flush()

    path = save_module(out / f"{run_name}.pt", net, task=task.name, algo=cfg.algo, config=dataclasses.asdict(cfg),
                       train_steps=steps, converged=converged)
    return TrainResult(converged=converged, train_steps=steps, train_time_s=train_time, check_time_s=check_time,
                       checks=checks, collisions=collisions, episodes=episodes, lsqi_lambda=lam,
                       checkpoint=str(path), tensorboard=tb_dir, net=net, config=cfg)


def report(result: TrainResult, out=None) -> None:
    """One paragraph on a finished run: status, steps, times, and what it wrote (to ``out``, default stdout)."""
    out = sys.stdout if out is None else out
    cfg = result.config
    algo = f"{cfg.algo}/{cfg.init}" if cfg.algo == "rnql" else cfg.algo
    status = "converged" if result.converged else "did NOT converge"
    print(f"{cfg.task} {algo} seed {cfg.seed}: {status} after {result.train_steps} learning steps, "
          f"{result.train_time_s:.1f} s of training (+{result.check_time_s:.1f} s in {result.checks} greedy "
          f"checks), {result.collisions} collisions", file=out)
    print(f"wrote {result.checkpoint}", file=out)
    if result.tensorboard:
        print(f"wrote TensorBoard logs to {result.tensorboard} (tensorboard --logdir {result.tensorboard})", file=out)
