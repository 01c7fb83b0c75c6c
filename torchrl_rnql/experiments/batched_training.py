"""N behaviour modules trained in one pipeline: the seeds of one configuration, side by side.

:func:`train_batch` is :func:`~torchrl_rnql.experiments.training.train` for ``N`` seeds at once::

    SeededVectorEnv (N seeded env copies, one TorchRL env of batch [N])
        -> BatchedOSELMQNet + BatchedBoltzmann (N learners, each with its own RNG stream)
        -> env.step_and_maybe_reset -> batched updater (RNQL: BatchedRLS; BPQL: exact SGD;
           DQN: BatchedMLPQNet + BatchedDQNUpdater, replay, target network, Adam; checked once it learns)
        -> every K steps, each learning learner's frozen greedy check (the stop rule) on the lean path;
           a learner that passes freezes (its weights, covariance and schedule stop changing).

Learner ``i`` computes what the same code computes alone (``N = 1``) with its seed (docs/batched.md).
Its environment copy is reset first with its seed. The run ends when every learner has converged or
after ``max_train_steps`` steps. A learner's ``train_time_s`` is the batch's wall time until it
converged (the learners share the loop), without the greedy checks.
"""
from __future__ import annotations

import dataclasses
import pathlib
import time
from typing import Optional, Sequence

import torch
from tensordict.nn import TensorDictSequential
from tqdm.auto import tqdm

from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner
from torchrl_rnql.batched_robust import make_batched_robust_learner
from torchrl_rnql.evaluation import GreedyQPolicy
from torchrl_rnql.experiments.behaviours import TASKS, BehaviourTask
from torchrl_rnql.experiments.checkpoints import check_fresh_output, save_module
from torchrl_rnql.experiments.config import ConfigError, TrainConfig
from torchrl_rnql.experiments.training import TrainResult
from torchrl_rnql.experiments.signals import Interrupted, stop_signals
from torchrl_rnql.robust import preset_with
from torchrl_rnql.vector_env import SeededVectorEnv

__all__ = ["check_batchable", "train_batch"]

_PER_LEARNER = ("seed",)


def check_batchable(cfgs: Sequence[TrainConfig]) -> None:
    """Raise :class:`ConfigError` unless the configurations differ in their seeds only.

    Any ``forgetting`` in ``(0, 1]`` batches (the batched learners' regularised forgetting, with the
    default ``max_trace``, as :func:`~torchrl_rnql.experiments.training.train` runs it).
    """
    if not cfgs:
        raise ConfigError("a batch needs at least one configuration")
    first = {k: v for k, v in dataclasses.asdict(cfgs[0]).items() if k not in _PER_LEARNER}
    for cfg in cfgs[1:]:
        other = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _PER_LEARNER}
        differ = sorted(k for k in first if first[k] != other[k])
        if differ:
            raise ConfigError(f"a batch's configurations may differ in their seeds only; these differ: {differ}")
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"a batch's seeds must be distinct, got {seeds}")
    if not 0 < cfgs[0].forgetting <= 1:
        raise ConfigError(f"forgetting: must be in (0, 1], got {cfgs[0].forgetting}")


def _learner(cfg: TrainConfig, n_obs: int, n_actions: int, seeds):
    """The batched rnql/bpql/dqn learner of ``cfg`` and its Boltzmann exploration."""
    learner = make_batched_learner(cfg.algo, n_obs, n_actions, seeds, num_hidden=cfg.num_hidden,
                                   activation=cfg.activation, hidden_scale=cfg.hidden_scale, gamma=cfg.gamma,
                                   init=cfg.init, init_samples=cfg.init_samples, alpha=cfg.alpha, eta=cfg.eta,
                                   covariance=cfg.covariance, forgetting=cfg.forgetting, lr=cfg.lr,
                                   dqn_cells=(cfg.dqn_cells,) * 2,
                                   replay_size=cfg.replay_size, batch_size=cfg.batch_size,
                                   target_update=cfg.target_update)
    return learner, BatchedBoltzmann(seeds, temperature=cfg.temperature, temperature_min=cfg.temperature_min,
                                     decay=cfg.temperature_decay)


def train_batch(cfgs: Sequence[TrainConfig], out="outputs/train", *, task: Optional[BehaviourTask] = None,
                env_kwargs: Optional[dict] = None, preset_options: Optional[dict] = None,
                overwrite: bool = False) -> list[TrainResult]:
    """Train the seeds of one configuration as ``N = len(cfgs)`` learners; one result per learner.

    ``preset_options`` (with ``preset="robust"`` only) override fields of the preset (a tuning run;
    ``gamma`` among them replaces the task's); they are saved in each module's checkpoint.

    Writes ``<out>/<run_name>.pt`` per learner and, with ``tensorboard``, one TensorBoard run per
    learner under ``<out>/tensorboard/``. A batch keeps no resumable state: SIGINT, SIGTERM or SIGHUP
    stop it at the next step, save every learner's module as it stands (``interrupted`` in its
    checkpoint), and raise :class:`~torchrl_rnql.experiments.signals.Interrupted`. A module file
    already in ``out`` is refused unless ``overwrite`` (docs/reliability.md).
    """
    check_batchable(cfgs)
    cfg = cfgs[0]
    if preset_options and cfg.preset != "robust":
        raise ValueError(f"preset_options apply to preset='robust', got preset={cfg.preset!r}")
    preset_options = dict(preset_options or {})
    preset_with(preset_options)  # an unknown field raises before anything is built
    task = task or TASKS[cfg.task]
    out = pathlib.Path(out)
    check_fresh_output(out, [out / f"{c.run_name}.pt" for c in cfgs], overwrite=overwrite)
    seeds = [c.seed for c in cfgs]
    n = len(seeds)
    world = cfg.world or task.default_world
    env_kwargs = task.env_options(cfg, env_kwargs)
    check_env = task.check_env(world, cfg, env_kwargs)
    env = SeededVectorEnv(task.env_id, seeds, max_episode_steps=cfg.max_episode_steps, world=world,
                          start=task.train_start, **env_kwargs)
    n_obs = env.observation_spec["observation"].shape[-1]
    n_actions = int(env.action_spec.space.n)
    if cfg.preset == "robust":  # docs/robust.md: the preset's learner and epsilon-greedy, the task's gamma
        learner, exploration = make_batched_robust_learner(n_obs, n_actions, seeds,
                                                           **{"gamma": cfg.gamma, **preset_options})
    else:
        learner, exploration = _learner(cfg, n_obs, n_actions, seeds)
    policy = TensorDictSequential(learner.actor, exploration)
    updater = learner.updater
    writers = []
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writers = [SummaryWriter(str(out / "tensorboard" / c.run_name)) for c in cfgs]

    active = torch.ones(n, dtype=torch.bool)
    steps = torch.zeros(n, dtype=torch.int64)
    collisions = torch.zeros(n, dtype=torch.int64)
    episodes = torch.zeros(n, dtype=torch.int64)
    episode_return = torch.zeros(n, dtype=torch.float64)
    converged = [False] * n
    checks = [0] * n
    curves: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    train_time = [0.0] * n
    check_time = 0.0
    td = env.reset()
    bar = tqdm(total=cfg.max_train_steps, desc=f"{cfg.run_name.rsplit('_seed', 1)[0]} x{n}",
               disable=not cfg.progress, mininterval=0.5)
    t_start = time.perf_counter()
    with stop_signals() as stop:
        for step in range(1, cfg.max_train_steps + 1):
            with torch.no_grad():
                td = policy(td)
            transition, td = env.step_and_maybe_reset(td)
            metrics = updater.step(transition, active)
            exploration.step(1, active)
            steps += active
            nxt = transition["next"]
            reward = nxt["reward"].reshape(n).to(torch.float64)
            done = nxt["done"].reshape(n) & active
            terminated = nxt["terminated"].reshape(n) & active
            episode_return += reward * active
            if task.name == "avoidance":
                collisions += terminated
            for i in done.nonzero().flatten().tolist():
                episodes[i] += 1
                if writers:
                    writers[i].add_scalar("charts/episodic_return", float(episode_return[i]), int(steps[i]))
                episode_return[i] = 0.0
            if writers and step % 100 == 0:
                boltzmann = hasattr(exploration, "temperature")  # else the robust preset's epsilon-greedy
                temps = (exploration.temperature if boltzmann else exploration.eps).tolist()
                for i in active.nonzero().flatten().tolist():
                    writers[i].add_scalar("losses/td_loss", float(metrics["td_error"][i]) ** 2, int(steps[i]))
                    writers[i].add_scalar("losses/q_values", float(metrics["q_value"][i]), int(steps[i]))
                    writers[i].add_scalar("charts/temperature" if boltzmann else "charts/epsilon", temps[i], int(steps[i]))
                    writers[i].add_scalar("charts/collisions", int(collisions[i]), int(steps[i]))
            if step % cfg.check_every == 0:
                ready = active if cfg.algo == "bpql" else active & updater.initialized.reshape(n).cpu()
                t_check = time.perf_counter()
                for i in ready.nonzero().flatten().tolist():
                    check = task.check(check_env, GreedyQPolicy(learner.net.learner(i)), cfg)
                    checks[i] += 1
                    curves[i].append((int(steps[i]), check.curve_steps))
                    if writers:
                        writers[i].add_scalar("charts/greedy_check_steps", check.curve_steps, int(steps[i]))
                    if check.passed:
                        converged[i] = True
                        active[i] = False
                        train_time[i] = time.perf_counter() - t_start - check_time
                check_time += time.perf_counter() - t_check
                bar.set_postfix(converged=sum(converged), refresh=False)
            bar.update(1)
            if not bool(active.any()) or stop.requested:
                break
    elapsed = time.perf_counter() - t_start - check_time
    bar.close()
    env.close()
    results = []
    for i, c in enumerate(cfgs):
        net = learner.net.learner(i)
        if writers:
            writers[i].add_scalar("charts/converged", float(converged[i]), int(steps[i]))
            writers[i].close()
        path = save_module(out / f"{c.run_name}.pt", net, task=task.name, algo=c.algo, config=dataclasses.asdict(c),
                           train_steps=int(steps[i]), converged=converged[i],
                           **({"preset_options": preset_options} if preset_options else {}),
                           **({"interrupted": stop.signum} if stop.requested else {}))
        lam = float(updater.rls.lam[i]) if hasattr(updater, "rls") else 0.0
        results.append(TrainResult(
            converged=converged[i], train_steps=int(steps[i]), train_time_s=train_time[i] if converged[i] else elapsed,
            check_time_s=check_time, checks=checks[i], collisions=int(collisions[i]), episodes=int(episodes[i]),
            lsqi_lambda=lam, checkpoint=str(path), tensorboard=str(out / "tensorboard") if writers else "",
            net=net, config=c, learning_curve=curves[i]))
    if stop.requested:
        raise Interrupted(f"{stop.name} after {int(steps.max())} learning steps; a batch keeps no resumable state: "
                          f"each learner's module as it stood is saved in {out} (marked interrupted), and a rerun "
                          "with --overwrite starts again", stop.signum)
    return results
