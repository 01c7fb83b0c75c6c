"""Training one behaviour module (``rnql-train``; docs/experiments.md): :func:`train` is the one
training loop (:func:`~torchrl_rnql.experiments.batched_training.train_batch`) with one learner, and
what its results are (:class:`TrainResult`, :func:`report`).

Training time counts the loop (collection and learning), not the greedy checks.
"""
from __future__ import annotations

import dataclasses
import pathlib
import sys
from typing import Optional

from torchrl_rnql.experiments.behaviours import BehaviourTask
from torchrl_rnql.experiments.config import TrainConfig
from torchrl_rnql.experiments.signals import Interrupted
from torchrl_rnql.modules import OSELMQNet

__all__ = ["TrainResult", "TrainingInterrupted", "report", "state_path_for", "train"]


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
    learning_curve: list = dataclasses.field(default_factory=list)
    """``(learning step, value)`` at each check: the steps the greedy run from the first check start
    moved before a collision, a stall or the cap (avoidance), or its steps to the goal, else the cap
    (goal seeking); ``BehaviourTask.curve``"""
    check_tracks: dict = dataclasses.field(default_factory=dict)
    """the compact trajectories (``Rollout.track``) of the last check's runs, by start (avoidance;
    empty where the task keeps none or no check ran since the run started or resumed)"""


class TrainingInterrupted(Interrupted):
    """Training stopped by SIGINT, SIGTERM or SIGHUP after saving its state; resume it from :attr:`state_path`."""

    def __init__(self, state_path: pathlib.Path, steps: int, signum: int = 2) -> None:
        import signal

        super().__init__(signum, f"{signal.Signals(signum).name} after {steps} learning steps; state saved to "
                                 f"{state_path}")
        self.state_path = pathlib.Path(state_path)
        self.steps = steps


def state_path_for(cfg: TrainConfig, out) -> pathlib.Path:
    """Where a run writes its resumable state: ``<out>/<run_name>.state.pt``."""
    return pathlib.Path(out) / f"{cfg.run_name}.state.pt"


def train(cfg: TrainConfig, out="outputs/train", *, task: Optional[BehaviourTask] = None,
          env_kwargs: Optional[dict] = None, resume=None, overwrite: bool = False) -> TrainResult:
    """Train one behaviour module online until the stop rule holds or ``cfg.max_train_steps`` pass:
    :func:`~torchrl_rnql.experiments.batched_training.train_batch` with one learner (``N = 1``), the one
    training loop, for every algorithm and preset.

    Writes ``<out>/<run_name>.pt`` (the module) and, with ``cfg.tensorboard``,
    ``<out>/tensorboard/<run_name>/``. Every ``cfg.checkpoint_every`` steps (and on SIGINT, SIGTERM or
    SIGHUP) it writes its whole state to ``<out>/<run_name>.state.pt``; ``resume=`` that file continues
    the run exactly as if it had not stopped (the same final weights), and the file is removed when the
    run ends. On a signal it saves, then raises :class:`TrainingInterrupted`. A fresh run (no
    ``resume``) into an ``out`` that holds this run name's module or state is refused
    (:class:`~torchrl_rnql.experiments.checkpoints.OutputError`) unless ``overwrite``; ``out`` is
    probed for writing before anything trains (docs/reliability.md). ``task`` overrides ``cfg.task``
    (for custom tasks).
    """
    from torchrl_rnql.experiments.batched_training import train_batch

    return train_batch([cfg], out, task=task, env_kwargs=env_kwargs, resume=resume, overwrite=overwrite)[0]


def report(result: TrainResult, out=None) -> None:
    """One paragraph on a finished run: status, steps, times, and what it wrote (to ``out``, default stdout)."""
    out = sys.stdout if out is None else out
    cfg = result.config
    algo = f"{cfg.algo}/{cfg.init}" if cfg.algo == "rnql" else cfg.algo
    algo = f"{cfg.algo} (preset {cfg.preset})" if cfg.preset != "none" else algo
    status = "converged" if result.converged else "did NOT converge"
    print(f"{cfg.task} {algo} seed {cfg.seed}: {status} after {result.train_steps} learning steps, "
          f"{result.train_time_s:.1f} s of training (+{result.check_time_s:.1f} s in {result.checks} greedy "
          f"checks), {result.collisions} collisions", file=out)
    print(f"wrote {result.checkpoint}", file=out)
    if result.tensorboard:
        print(f"wrote TensorBoard logs to {result.tensorboard} (tensorboard --logdir {result.tensorboard})", file=out)
