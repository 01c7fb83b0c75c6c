"""The two behaviour modules of the paper: what each learns, from where, and when it has learned.

A :class:`BehaviourTask` names the environment, the starts of training and of the greedy checks,
and the stop rule; :meth:`BehaviourTask.check` is the check that both training loops run. The
reasoning behind the stop rules (why a stall ends a run, why every start) is in docs/experiments.md
("The stop rules").
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any, Callable, Optional, Sequence

import gymnasium as gym
import numpy as np

import rnql_envs  # registers the RNQL/* ids
from torchrl_rnql.evaluation import Rollout, greedy_rollout, lockstep_rollouts
from torchrl_rnql.experiments.config import ConfigError

__all__ = ["AVOIDANCE", "GOAL_SEEKING", "TASKS", "BehaviourTask", "CheckResult", "StallDetector", "make_check_env",
           "OpenLoop", "moved_steps", "orbit_spread", "reached_goal", "steps_to_goal", "survived"]


class StallDetector:
    """A greedy run's stop rule besides a collision (avoidance, goal seeking and navigation): True
    once the robot stalls or orbits.

    - **Stall**: its net displacement over the last ``window`` steps is under ``min_displacement``
      map units (it spins or circles on the spot). Asked every step; the C avoidance step applies
      the same test (:meth:`stall_rule`).
    - **Orbit**: every ``sample_every`` steps its position, rounded to whole map units, is a sample
      (:attr:`track`, the run's compact trajectory); once the samples span ``orbit_window`` steps,
      the radius of gyration of the last ``orbit_window / sample_every + 1`` of them under
      ``min_spread`` map units is an orbit: the robot keeps to a small loop however far it moves
      (the open-loop turns -15, -15, 0, -15, 0 drive a loop of radius 13 that the stall test
      passes). ``orbit_window=0``: no orbit test (the samples are still kept).

    :attr:`ending` names the test that fired (``"stall"`` or ``"orbit"``). The thresholds were chosen
    on recorded runs (docs/experiments.md, "The stop rules"; ``scripts/orbit_rule_table.py``).
    """

    def __init__(self, window: int = 100, min_displacement: float = 20.0, *, orbit_window: int = 1000,
                 min_spread: float = 50.0, sample_every: int = 50) -> None:
        for name, value in (("window", window), ("sample_every", sample_every)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"StallDetector: {name} must be an int >= 1, got {value!r}")
        if isinstance(orbit_window, bool) or not isinstance(orbit_window, int) or orbit_window < 0 or (
                orbit_window and (orbit_window % sample_every or orbit_window < 2 * sample_every)):
            raise ValueError(f"StallDetector: orbit_window must be 0 or a multiple >= 2 of sample_every="
                             f"{sample_every}, got {orbit_window!r}")
        for name, value in (("min_displacement", min_displacement), ("min_spread", min_spread)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
                raise ValueError(f"StallDetector: {name} must be a finite number >= 0, got {value!r}")
        self.window = window
        self.min_displacement = min_displacement
        self.orbit_window = orbit_window
        self.min_spread = min_spread
        self.sample_every = sample_every
        self.track: list = []
        """``[x, y]`` (whole map units) every ``sample_every`` steps"""
        self.ending: Optional[str] = None
        self._xy = collections.deque(maxlen=window + 1)
        self._steps = 0

    def __call__(self, info: dict) -> bool:
        pose = info["pose"]
        x, y = float(pose[0]), float(pose[1])
        self._xy.append((x, y))
        self._steps += 1
        if len(self._xy) > self.window:
            (x0, y0), (x1, y1) = self._xy[0], self._xy[-1]
            if math.hypot(x1 - x0, y1 - y0) < self.min_displacement:
                self.ending = "stall"
                return True
        return self._steps % self.sample_every == 0 and self.sample(x, y)

    def sample(self, x: float, y: float) -> bool:
        """Add the position of a step that is a multiple of ``sample_every`` (the run did not end
        there) to :attr:`track`; True (and :attr:`ending` ``"orbit"``) once the orbit test holds.
        The stall test is :meth:`__call__`'s (or the C step's, see :meth:`stall_rule`)."""
        self.track.append([round(x), round(y)])
        n = self.orbit_window // self.sample_every + 1
        if not self.orbit_window or len(self.track) < n:
            return False
        if orbit_spread(self.track[-n:]) < self.min_spread:
            self.ending = "orbit"
            return True
        return False

    def stall_rule(self) -> Optional[tuple[int, float]]:
        """``(window, min_displacement)`` for a runner that applies the stall test itself (the C
        avoidance step of :func:`~torchrl_rnql.evaluation.lockstep_rollouts`, which then calls
        :meth:`sample` every ``sample_every`` steps); None once this detector has seen a pose, or
        for a subclass with its own rule."""
        if type(self).__call__ is not StallDetector.__call__ or type(self).sample is not StallDetector.sample or (
                self._xy or self.track):
            return None
        return self.window, float(self.min_displacement)


class OpenLoop:
    """A policy that repeats a sequence of action indices whatever the robot senses: the degenerate
    policies (spins, circles, orbits) the avoidance stop rule must fail (``tests/test_orbit_rule.py``,
    ``scripts/orbit_rule_table.py``). ``actions`` answers every run of a lockstep check at once."""

    def __init__(self, turns):
        self.turns, self.t = turns, 0

    def actions(self, observations):
        action = self.turns[self.t % len(self.turns)]
        self.t += 1
        return np.full(len(observations), action, dtype=np.int64)

    def __call__(self, observation):
        return int(self.actions(observation[None])[0])


def orbit_spread(points: Sequence) -> float:
    """The radius of gyration of ``points`` (``[[x, y], ...]``): the root mean square distance from
    their centroid, the orbit test's spread (:class:`StallDetector`)."""
    n = len(points)
    if n == 0:
        raise ValueError("orbit_spread: no points")
    mx = sum(p[0] for p in points) / n
    my = sum(p[1] for p in points) / n
    return math.sqrt(sum((p[0] - mx) ** 2 + (p[1] - my) ** 2 for p in points) / n)


def survived(rollout: Rollout, cfg) -> bool:
    """Avoidance stop rule: the greedy policy moved ``cfg.success_steps`` steps without a collision
    and without stalling or orbiting (:class:`StallDetector`)."""
    return rollout.steps >= cfg.success_steps and not rollout.terminated


def reached_goal(rollout: Rollout, cfg) -> bool:
    """Goal-seeking stop rule: the greedy policy reached the goal from the training start (not a
    collision, a stall or an orbit, which also end the run as terminated: :attr:`Rollout.outcome`)."""
    return rollout.outcome == "reached"


def moved_steps(rollout: Rollout, cfg) -> int:
    """Avoidance learning curve: the steps a greedy run moved before a collision, a stall or the cap."""
    return rollout.steps


def steps_to_goal(rollout: Rollout, cfg) -> int:
    """Goal-seeking learning curve: the steps to the goal, or the cap ``cfg.success_steps`` if not reached."""
    return rollout.steps if reached_goal(rollout, cfg) else cfg.success_steps


@dataclasses.dataclass
class CheckResult:
    """One stop-rule check (:meth:`BehaviourTask.check`).

    Attributes:
        passed: the stop rule held from every start checked.
        rollouts: the greedy runs that ended, by start, in the order of the check's starts. The
            starts run in lockstep and the check stops at the first step where a run fails, so a
            failed check holds the runs that had ended by then (the failing one among them); a
            passed check holds every start's run.
        curve_steps: the learning-curve value: the least of ``BehaviourTask.curve`` over the ended
            runs (avoidance: the collision-free steps from the worst start, the cap if all survive).
    """

    passed: bool
    rollouts: dict
    curve_steps: int

    @property
    def first(self) -> Rollout:
        """The first run that ended (the failing one of a failed check)."""
        return next(iter(self.rollouts.values()))


@dataclasses.dataclass
class BehaviourTask:
    """What one behaviour module learns: its environment, starts and stop rule."""

    name: str
    env_id: str
    default_world: str
    train_start: Any
    """start of training episodes: 'random' or a named start of the world"""
    check_start: Any
    """start of the greedy checks (with ``check_starts="first"`` the only one; with "all" the first)"""
    succeeded: Callable[[Rollout, Any], bool]
    """the stop rule applied to each greedy run of a check"""
    make_until: Optional[Callable[[], Callable[[dict], bool]]] = None
    """a fresh extra end condition for each greedy run (see greedy_rollout's ``until``)"""
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    """environment options of training, checks and tests"""
    all_check_starts: Sequence = ()
    """the starts of a ``check_starts="all"`` check, after ``check_start`` (empty: ``check_start`` only)"""
    config_env_options: Sequence[str] = ()
    """TrainConfig fields passed to the environment as options of the same name (:meth:`env_options`)"""
    curve: Callable[[Rollout, Any], int] = moved_steps
    """the learning-curve value of a check's first run"""

    def greedy(self, env, policy, max_steps: int, **kwargs) -> Rollout:
        """A greedy run of ``policy`` on ``env`` with this task's end conditions."""
        until = self.make_until() if self.make_until is not None else None
        return greedy_rollout(env, policy, max_steps=max_steps, until=until, **kwargs)

    def greedy_runs(self, envs, policy, max_steps: int, **kwargs) -> list:
        """:meth:`greedy` on each of ``envs`` at once, in lockstep (each with a fresh end condition):
        :func:`~torchrl_rnql.evaluation.lockstep_rollouts` with ``kwargs`` (``options``, ``failed``)."""
        untils = [self.make_until() if self.make_until is not None else None for _ in envs]
        return lockstep_rollouts(envs, policy, max_steps=max_steps, untils=untils, **kwargs)

    def check_starts(self, mode: str = "all") -> tuple:
        """The starts of a check, ``check_start`` first: ``mode="first"`` that one only, ``"all"``
        also every other start of ``all_check_starts``."""
        if mode not in ("all", "first"):
            raise ConfigError(f"check_starts: expected 'all' or 'first', got {mode!r}")
        rest = [s for s in self.all_check_starts if s != self.check_start] if mode == "all" else []
        return (self.check_start, *rest)

    def check(self, envs, policy, cfg) -> CheckResult:
        """The stop-rule check of the frozen greedy ``policy``: one run of up to ``cfg.success_steps``
        steps from each start of ``check_starts(cfg.check_starts)``, passed only if ``succeeded``
        holds for every run (docs/experiments.md, "The stop rules").

        ``envs`` holds one environment per start (:meth:`check_env`); the runs advance in lockstep
        (:func:`~torchrl_rnql.evaluation.lockstep_rollouts`, one forward pass for all of them per
        step), and the check stops at the first step where a run fails, so a policy
        that fails from some start costs a few steps rather than a full run from each start before
        it. Each run is the one :meth:`greedy` gives from that start, step for step: a named start
        has no randomness and the environments no noise.
        """
        starts = self.check_starts(cfg.check_starts)
        if not isinstance(envs, (list, tuple)) or len(envs) != len(starts):
            raise ValueError(f"check: expected a list of {len(starts)} environments (one per start {list(starts)}, "
                             f"see check_env), got {type(envs).__name__}")
        runs = self.greedy_runs(envs, policy, cfg.success_steps, options=[{"start": s} for s in starts],
                                failed=lambda r: not self.succeeded(r, cfg))
        rollouts = {s: r for s, r in zip(starts, runs) if r is not None}
        passed = all(self.succeeded(r, cfg) for r in rollouts.values()) and len(rollouts) == len(starts)
        return CheckResult(passed=passed, rollouts=rollouts,
                           curve_steps=min(int(self.curve(r, cfg)) for r in rollouts.values()))

    def check_env(self, world: str, cfg, env_kwargs: Optional[dict] = None) -> list:
        """The environments of :meth:`check` in ``world``, one per start of the check (lean,
        unwrapped), with :meth:`env_options`; :class:`ConfigError` if the world lacks a named start
        of the check."""
        kwargs = self.env_options(cfg, env_kwargs)
        named = rnql_envs.World.load(world).starts
        missing = [s for s in self.check_starts(cfg.check_starts) if isinstance(s, str) and s not in named]
        if missing:
            raise ConfigError(f"check_starts={cfg.check_starts!r}: world {world!r} has no start(s) {missing} "
                              f"(its named starts: {', '.join(named) or 'none'})")
        return [make_check_env(self, world, **kwargs) for _ in self.check_starts(cfg.check_starts)]

    def env_options(self, cfg, env_kwargs: Optional[dict] = None) -> dict:
        """The environment options of training, checks and tests: ``env_kwargs`` over the task's,
        with the :attr:`config_env_options` fields of ``cfg``. A different value of one of those in
        ``env_kwargs`` or the task's options raises :class:`ConfigError` (set it in ``cfg``)."""
        kwargs = {**self.env_kwargs, **(env_kwargs or {})}
        for name in self.config_env_options:
            value = getattr(cfg, name)
            if name in kwargs and kwargs[name] != value:
                raise ConfigError(f"{name}: the environment options give {kwargs[name]!r} but the config gives "
                                  f"{value!r}; set it in the config only")
            kwargs[name] = value
        return kwargs


AVOIDANCE = BehaviourTask(
    name="avoidance",
    env_id="RNQL/Avoidance-v0",
    default_world="simple",
    train_start="random",
    check_start="nav_1",
    succeeded=survived,
    make_until=StallDetector,
    all_check_starts=("nav_1", "nav_2", "nav_3", "nav_4"),
    config_env_options=("forward_reward",),
)
"""Avoidance: random collision-free starts in ``simple``; greedy checks from ``nav_1`` (and, with
``check_starts="all"``, the training world's other three named starts)."""

GOAL_SEEKING = BehaviourTask(
    name="goal_seeking",
    env_id="RNQL/GoalSeeking-v0",
    default_world="open",
    train_start="train",
    check_start="train",
    succeeded=reached_goal,
    make_until=StallDetector,
    curve=steps_to_goal,
)
"""Goal seeking: training and checks from (49, 52, 0) in ``open`` (the paper's Fig. 8); a greedy run
that stalls or orbits ends there, as a failure (the same :class:`StallDetector` as avoidance's)."""

TASKS = {task.name: task for task in (AVOIDANCE, GOAL_SEEKING)}
"""The tasks by name (``rnql-train --task``)."""


def make_check_env(task: BehaviourTask, world: str, start=None, **env_kwargs) -> gym.Env:
    """The environment of the greedy checks and tests, without wrappers (the lean path)."""
    kwargs = {**task.env_kwargs, **env_kwargs}
    return gym.make(task.env_id, world=world, start=task.check_start if start is None else start, **kwargs).unwrapped
