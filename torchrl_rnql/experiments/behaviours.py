"""The two behaviour modules of the paper: what each learns, from where, and when it has learned.

A :class:`BehaviourTask` names the environment, the starts of training and of the greedy checks,
and the stop rule. The reasoning behind the stop rules (why a stall ends a run) is in
docs/experiments.md.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any, Callable, Optional

import gymnasium as gym

import rnql_envs  # noqa: F401  (registers the RNQL/* ids)
from torchrl_rnql.evaluation import Rollout, greedy_rollout

__all__ = ["AVOIDANCE", "GOAL_SEEKING", "TASKS", "BehaviourTask", "StallDetector", "make_check_env",
           "reached_goal", "survived"]


class StallDetector:
    """True once the robot's net displacement over the last ``window`` steps is under
    ``min_displacement`` map units: it is spinning or circling on the spot, not moving.

    See docs/experiments.md ("The stop rules").
    """

    def __init__(self, window: int = 100, min_displacement: float = 20.0) -> None:
        self.window = window
        self.min_displacement = min_displacement
        self._xy = collections.deque(maxlen=window + 1)

    def __call__(self, info: dict) -> bool:
        pose = info["pose"]
        self._xy.append((float(pose[0]), float(pose[1])))
        if len(self._xy) <= self.window:
            return False
        (x0, y0), (x1, y1) = self._xy[0], self._xy[-1]
        return math.hypot(x1 - x0, y1 - y0) < self.min_displacement


def survived(rollout: Rollout, cfg) -> bool:
    """Avoidance stop rule: the greedy policy moved ``cfg.success_steps`` steps without a collision
    and without stalling (:class:`StallDetector`)."""
    return rollout.steps >= cfg.success_steps and not rollout.terminated


def reached_goal(rollout: Rollout, cfg) -> bool:
    """Goal-seeking stop rule: the greedy policy reached the goal from the training start."""
    return rollout.terminated and not rollout.info["collision"]


@dataclasses.dataclass
class BehaviourTask:
    """What one behaviour module learns: its environment, starts and stop rule."""

    name: str
    env_id: str
    default_world: str
    train_start: Any
    """start of training episodes: 'random' or a named start of the world"""
    check_start: Any
    """start of the greedy checks"""
    succeeded: Callable[[Rollout, Any], bool]
    """the stop rule applied to a greedy check"""
    make_until: Optional[Callable[[], Callable[[dict], bool]]] = None
    """a fresh extra end condition for each greedy run (see greedy_rollout's ``until``)"""
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    """environment options of training, checks and tests"""

    def greedy(self, env, policy, max_steps: int, **kwargs) -> Rollout:
        """A greedy run of ``policy`` on ``env`` with this task's end conditions."""
        until = self.make_until() if self.make_until is not None else None
        return greedy_rollout(env, policy, max_steps=max_steps, until=until, **kwargs)


AVOIDANCE = BehaviourTask(
    name="avoidance",
    env_id="RNQL/Avoidance-v0",
    default_world="simple",
    train_start="random",
    check_start="nav_1",
    succeeded=survived,
    make_until=StallDetector,
)
"""Avoidance: random collision-free starts in ``simple``; greedy checks from ``nav_1``."""

GOAL_SEEKING = BehaviourTask(
    name="goal_seeking",
    env_id="RNQL/GoalSeeking-v0",
    default_world="open",
    train_start="train",
    check_start="train",
    succeeded=reached_goal,
)
"""Goal seeking: training and checks from (49, 52, 0) in ``open`` (the paper's Fig. 8)."""

TASKS = {task.name: task for task in (AVOIDANCE, GOAL_SEEKING)}
"""The tasks by name (``rnql-train --task``)."""


def make_check_env(task: BehaviourTask, world: str, start=None, **env_kwargs) -> gym.Env:
    """The environment of the greedy checks and tests, without wrappers (the lean path)."""
    kwargs = {**task.env_kwargs, **env_kwargs}
    return gym.make(task.env_id, world=world, start=task.check_start if start is None else start, **kwargs).unwrapped
