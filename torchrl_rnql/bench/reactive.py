"""Two reactive navigators that learn nothing: an artificial potential field and a bug-style follower.

They are the baselines of the learned navigator (the switch of eq. 9, :class:`~torchrl_rnql.BehaviourSwitch`)
on the same sensors and actions. Each reads only the observation of ``RNQL/Navigation-v0``
(docs/worlds.md, "The tasks and their rewards"): the ranges ``d_i / d_max``, the goal's bearing
``theta_e / pi`` and its distance ``d_g / D``, plus its own memory, and answers a discrete action index,
like ``BehaviourSwitch.numpy_policy()``; ``reset()`` clears the memory at the start of an episode.

- :class:`PotentialField` (Khatib 1986): a unit attraction along the goal bearing plus Khatib's repulsion
  ``k (1/rho - 1/rho_0) / rho^2`` away from each sensor whose reading ``rho = d / d_max`` is inside
  the influence distance ``rho_0``, summed as vectors in the robot frame; the action is the heading
  change closest to the direction of the sum. No memory.
- :class:`BugFollower` (tangent-bug-like, with the leaving rule of Kamon and Rivlin's DistBug, 1997):
  head for the goal; when an obstacle is within ``block_distance`` ahead, follow its boundary with it on
  one side at ``follow_distance``; leave it when the goal is visible along its bearing, or when the
  free range ``F`` along the bearing gives ``d_g - F <= d_min - leave_margin`` (``d_min``: the least goal
  distance since the hit). Memory: the mode, the side, ``d_min`` and a turn residual.

Angles are counter-clockwise in the robot frame, as in the env: sensor -90 looks right, a positive
action turns left and ``theta_e > 0`` puts the goal on the left. :data:`DEFAULTS` is the one table of
the tuned parameters; :mod:`torchrl_rnql.bench.reactive_tuning` chose them on the tuning worlds.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["DEFAULTS", "BugFollower", "PotentialField", "ReactiveError", "make_controller"]

DEFAULTS = {
    "potential_field": {"repulsion": 0.01, "influence": 25.0},
    "bug": {"follow_distance": 10.0, "block_distance": 18.0, "leave_margin": 5.0, "side": "near"},
}
"""The one table of the controllers' defaults: the configuration :func:`~torchrl_rnql.bench.reactive_tuning.tune_reactive`
scored best on the tuning worlds (``benchmarks/results/reactive_tuning.jsonl``); distances are map units."""

_SIDES = ("left", "right", "near")


class ReactiveError(ValueError):
    """A bad parameter or observation of a reactive controller; the message names it."""


def _number(name: str, value: Any, *, lo: float, hi: float = math.inf, lo_open: bool = True) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ReactiveError(f"{name} must be a number, got {value!r}")
    value = float(value)
    below = value <= lo if lo_open else value < lo
    if not math.isfinite(value) or below or value > hi:
        raise ReactiveError(f"{name} must be a finite number in {'(' if lo_open else '['}{lo}, {hi}], got {value!r}")
    return value


def _degrees(name: str, values: Any) -> np.ndarray:
    """A non-empty 1-D sequence of finite degrees, as radians."""
    try:
        out = np.radians(np.array(values, dtype=np.float64))
    except (TypeError, ValueError):
        out = np.empty(0)
    if out.ndim != 1 or out.size == 0 or not np.all(np.isfinite(out)):
        raise ReactiveError(f"{name} must be a non-empty sequence of finite degrees, got {values!r}")
    return out


class _Reactive:
    """What both controllers share: the sensor and action geometry, the observation, the closest action."""

    name = ""

    def __init__(self, sensor_angles, sensor_range: float, actions, *, diagonal: float, speed: float = 2.0) -> None:
        angles, turns = _degrees("sensor_angles", sensor_angles), _degrees("actions", actions)
        self.sensor_angles = angles
        self.actions = turns
        self.sensor_range = _number("sensor_range", sensor_range, lo=0.0)
        self.diagonal = _number("diagonal", diagonal, lo=0.0)
        self.speed = _number("speed", speed, lo=0.0)

    @classmethod
    def for_env(cls, env, **params):
        """The controller for ``env`` (a Navigation env, wrapped or not), from its public attributes:
        the sensor angles, ``sensor_range``, the actions, the arena diagonal and the speed."""
        base = env.unwrapped
        if getattr(base, "continuous", True) or not hasattr(base, "needs_avoidance"):
            raise ReactiveError(f"the env must be an RNQL/Navigation-v0 env with discrete actions, got {base!r}")
        return cls(base.sensor.angles_deg, base.sensor_range, base.actions_deg, diagonal=base.world.diagonal,
                   speed=base.speed, **params)

    def _split(self, observation) -> tuple[np.ndarray, float, float]:
        """``(ranges in map units, theta_e in radians, d_g in map units)`` of one observation."""
        obs = np.asarray(observation, dtype=np.float64)
        n = self.sensor_angles.size
        if obs.shape != (n + 2,):
            raise ReactiveError(f"observation must have shape ({n + 2},) (the ranges, theta_e / pi, d_g / D), got {obs.shape}")
        return obs[:n] * self.sensor_range, float(obs[n]) * math.pi, float(obs[n + 1]) * self.diagonal

    def _closest(self, angle: float) -> int:
        """The action whose heading change is closest to ``angle`` (radians; the first of a tie)."""
        return int(np.argmin(np.abs(self.actions - angle)))

    def reset(self) -> None:
        """Forget the episode (the start of a new one)."""

    @property
    def params(self) -> dict:
        raise NotImplementedError


class PotentialField(_Reactive):
    """Khatib's (1986) artificial potential field on the range ring, with discrete heading changes.

    Keyword Args:
        repulsion: the repulsive gain ``k`` relative to the unit attraction (>= 0).
        influence: ``d_0``, the reading below which a sensor repels, map units, in ``(0, sensor_range]``.
    """

    name = "potential_field"

    def __init__(self, sensor_angles, sensor_range, actions, *, diagonal, speed=2.0,
                 repulsion: float = DEFAULTS["potential_field"]["repulsion"],
                 influence: float = DEFAULTS["potential_field"]["influence"]) -> None:
        super().__init__(sensor_angles, sensor_range, actions, diagonal=diagonal, speed=speed)
        self.repulsion = _number("repulsion", repulsion, lo=0.0, lo_open=False)
        self.influence = _number("influence", influence, lo=0.0, hi=self.sensor_range)
        self._away = -np.stack([np.cos(self.sensor_angles), np.sin(self.sensor_angles)], axis=1)

    @property
    def params(self) -> dict:
        return {"repulsion": self.repulsion, "influence": self.influence}

    def force(self, observation) -> np.ndarray:
        """The summed force ``[f_x, f_y]`` in the robot frame (x ahead, y to the left)."""
        ranges, theta_e, _ = self._split(observation)
        rho = np.maximum(ranges / self.sensor_range, 1e-3)
        rho0 = self.influence / self.sensor_range
        magnitude = np.where(rho < rho0, self.repulsion * (1.0 / rho - 1.0 / rho0) / rho**2, 0.0)
        return np.array([math.cos(theta_e), math.sin(theta_e)]) + magnitude @ self._away

    def __call__(self, observation) -> int:
        fx, fy = self.force(observation)
        return self._closest(math.atan2(fy, fx))


class BugFollower(_Reactive):
    """A bug-style navigator: go to the goal, follow a blocking boundary, leave by DistBug's rule.

    Keyword Args:
        follow_distance: the range kept to the followed boundary, map units, in ``(0, sensor_range)``.
        block_distance: a reading ahead (within 45 degrees of the heading) below this starts a boundary
            follow, map units, in ``(0, sensor_range)``.
        leave_margin: the progress over ``d_min`` that leaving needs, map units (>= 0).
        side: which side the boundary is kept on: ``"left"``, ``"right"``, or ``"near"`` (at each hit, the
            side of the nearest reading; a tie turns towards the goal's side).
    """

    name = "bug"

    def __init__(self, sensor_angles, sensor_range, actions, *, diagonal, speed=2.0,
                 follow_distance: float = DEFAULTS["bug"]["follow_distance"],
                 block_distance: float = DEFAULTS["bug"]["block_distance"],
                 leave_margin: float = DEFAULTS["bug"]["leave_margin"], side: str = DEFAULTS["bug"]["side"]) -> None:
        super().__init__(sensor_angles, sensor_range, actions, diagonal=diagonal, speed=speed)
        self.follow_distance = _number("follow_distance", follow_distance, lo=0.0, hi=self.sensor_range)
        self.block_distance = _number("block_distance", block_distance, lo=0.0, hi=self.sensor_range)
        self.leave_margin = _number("leave_margin", leave_margin, lo=0.0, lo_open=False)
        if side not in _SIDES:
            raise ReactiveError(f"side must be one of {_SIDES}, got {side!r}")
        self.side = side
        a = self.sensor_angles
        self._ahead = np.abs(a) <= math.radians(45.0) + 1e-9
        if not self._ahead.any():
            raise ReactiveError("sensor_angles must hold a sensor within 45 degrees of the heading (to see what blocks)")
        spacing = np.diff(np.sort(a)).max() if a.size > 1 else math.radians(45.0)
        self._span = np.abs(a).max() + 0.5 * spacing  # the goal bearings a sensor looks along
        self._cone = 0.75 * spacing
        # wall-side sensors and their perpendicular reach, per sign (+1: boundary on the right)
        self._wall = {s: (s * a < 0) & (np.abs(a) >= math.radians(30.0) - 1e-9) for s in (1, -1)}
        for s, mask in self._wall.items():
            if not mask.any():
                raise ReactiveError(f"sensor_angles must hold a sensor at 30 degrees or more on the {'right' if s > 0 else 'left'} "
                                    "(to follow a boundary there)")
        self._sin = np.abs(np.sin(a))
        self._wrap = self.speed / self.follow_distance  # the turn per step that circles a corner at follow_distance
        self.reset()

    @property
    def params(self) -> dict:
        return {"follow_distance": self.follow_distance, "block_distance": self.block_distance,
                "leave_margin": self.leave_margin, "side": self.side}

    def reset(self) -> None:
        self.following = 0  # 0: heading for the goal; +1 / -1: following with the boundary right / left
        self.d_min = math.inf
        self._residual = 0.0

    def _free_range(self, ranges: np.ndarray, theta_e: float) -> float:
        """F, the free range along the goal bearing: the least reading of the sensors either side of it
        (within 3/4 of the widest sensor spacing), 0 when the bearing is outside the sensors' span."""
        near = np.abs(self.sensor_angles - theta_e) <= self._cone
        if abs(theta_e) > self._span or not near.any():
            return 0.0
        return float(ranges[near].min())

    def _nearer_side(self, ranges: np.ndarray, theta_e: float) -> int:
        """+1 when the nearest reading is on the right (keep the boundary there), -1 on the left; a tie
        (e.g. one sensor straight ahead) turns towards the goal's side."""
        a = self.sensor_angles
        right, left = ranges[a < 0].min(initial=np.inf), ranges[a > 0].min(initial=np.inf)
        if right != left:
            return 1 if right < left else -1
        return 1 if theta_e >= 0 else -1

    def _turn(self, angle: float) -> int:
        """The action closest to ``angle`` plus the carried residual, so that a run of steps turns ``angle``
        on average; the residual is what the chosen action missed."""
        wanted = angle + self._residual
        index = self._closest(wanted)
        limit = float(np.abs(self.actions).max())
        self._residual = float(np.clip(wanted - self.actions[index], -limit, limit))
        return index

    def __call__(self, observation) -> int:
        ranges, theta_e, d_g = self._split(observation)
        ahead = float(ranges[self._ahead].min())
        if self.following:
            self.d_min = min(self.d_min, d_g)
            free = self._free_range(ranges, theta_e)
            if free > self.block_distance and (free >= d_g or d_g - free <= self.d_min - self.leave_margin):
                self.following, self._residual = 0, 0.0
        elif ahead < self.block_distance:
            self.following = {"right": 1, "left": -1}.get(self.side) or self._nearer_side(ranges, theta_e)
            self.d_min = d_g
            self._residual = 0.0
        if not self.following:
            return self._closest(theta_e)
        s = self.following  # +1: boundary on the right, turn left (positive) away from it
        if ahead < self.block_distance:
            return self._closest(s * math.pi)
        wall = self._wall[s]
        side = float((ranges[wall] * self._sin[wall]).min())
        if side >= self.sensor_range * 0.999 * self._sin[wall].min():
            return self._turn(-s * self._wrap)  # nothing on that side: circle the corner
        error = self.follow_distance - side  # > 0: too close
        return self._turn(s * math.radians(3.0) * error)


def make_controller(name: str, env, **params):
    """``PotentialField`` (``"potential_field"``) or ``BugFollower`` (``"bug"``) for ``env``."""
    kinds = {PotentialField.name: PotentialField, BugFollower.name: BugFollower}
    if name not in kinds:
        raise ReactiveError(f"controller must be one of {sorted(kinds)}, got {name!r}")
    return kinds[name].for_env(env, **params)
