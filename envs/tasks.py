"""The three robot tasks as gymnasium environments, and their rewards (paper eqs. 32-36, spec §7).

- :class:`AvoidanceEnv` (``RNQL/Avoidance-v0``): wander without collision.
  Observation ``d_i / d_max`` per sensor; reward :func:`avoidance_reward`; terminated on collision.
- :class:`GoalSeekingEnv` (``RNQL/GoalSeeking-v0``): reach the goal, obstacles ignored.
  Observation ``[theta_e / pi, d_g / D]``; reward :func:`goal_seeking_reward`; terminated at the
  goal, or on touching a wall or obstacle (there are none in its ``open`` training world).
- :class:`NavigationEnv` (``RNQL/Navigation-v0``): reach the goal without collision.
  Observation ``[d_1/d_max, ..., d_n/d_max, theta_e/pi, d_g/D]``; reward
  :func:`navigation_reward`; terminated at the goal or on collision. The switching navigator
  (eq. 9) reads the first ``n`` entries as the avoidance state and the last two as the
  goal-seeking state.

Here ``d_i`` are the range readings (map units), ``d_max`` the sensor range, ``d_g`` the distance
from the robot's centre to the goal, ``D`` the arena diagonal and
``theta_e = wrap(atan2(y_g - y, x_g - x) - theta)`` in ``(-pi, pi]`` the heading error.

Every step returns ``info`` with exactly these keys: ``"pose"`` (``np.ndarray [x, y, theta]``),
``"ranges"`` (``np.ndarray`` of raw ranges, map units), ``"min_range"`` (``np.float64``, map
units), ``"collision"`` (``np.bool_``) and ``"goal_distance"`` (``np.float64``, map units; NaN when
the task has no goal). The scalars are numpy scalars so TorchRL's info dict reader takes them.

Version history: v0 is the first release.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from .robot import (
    OBSTACLE_FILTER,
    DifferentialDrive,
    RangeSensor,
    RobotBody,
    ShapeCategory,
    wrap_angle,
)
from .world import World

__all__ = [
    "DEFAULT_SENSOR_ANGLES",
    "DEFAULT_ACTIONS",
    "repulsive_potential",
    "avoidance_reward",
    "goal_seeking_reward",
    "navigation_reward",
    "RobotEnv",
    "AvoidanceEnv",
    "GoalSeekingEnv",
    "NavigationEnv",
]

DEFAULT_SENSOR_ANGLES = (-90.0, -45.0, 0.0, 45.0, 90.0)
"""Sensor directions relative to the heading, degrees (spec §6)."""
DEFAULT_ACTIONS = (-30.0, -15.0, 0.0, 15.0, 30.0)
"""Heading change per step of each discrete action, degrees (spec §6)."""

_RANDOM = "random"


# --------------------------------------------------------------------------------------------------
# Rewards (paper eqs. 32-36; the equations are lost and reconstructed in spec §7).


def repulsive_potential(ranges: Sequence[float], influence_distance: float, gain: float) -> float:
    """Repulsive potential of the range readings (spec §7; among the lost paper eqs. 32-36).

    ``U_rep = sum over sensors with d_i < d0 of 0.5 * k * (1/d_i - 1/d0)^2``, with ``d_i`` in map
    units, ``d0 = influence_distance`` and ``k = gain``. A reading of 0 (touching) counts as a
    small positive distance so that ``U_rep`` stays finite.
    """
    inv_d0 = 1.0 / influence_distance
    total = 0.0
    for d in ranges:
        if d < influence_distance:
            diff = 1.0 / max(d, 1e-3) - inv_d0
            total += diff * diff
    return 0.5 * gain * total


def avoidance_reward(
    potential_before: float,
    potential_after: float,
    collided: bool,
    *,
    mode: str = "penalty",
    turn_fraction: float = 0.0,
    forward_reward: float = 0.0,
) -> float:
    """Avoidance reward (spec §7; among the lost paper eqs. 32-36): -1 on collision, else the
    repulsive term plus a reward for moving ahead.

    ``mode="penalty"`` (the default) gives ``-clip(U_rep(t+1), 0, 1)``: every step spent near an
    obstacle costs in proportion to how near. ``mode="difference"`` gives
    ``clip(U_rep(t) - U_rep(t+1), -1, 1)``, a potential-based shaping term that rewards moving
    away and telescopes over an episode. The default is the penalty because the avoidance module
    has no goal: with the difference form a robot that hovers at a constant distance from a wall
    earns 0 per step, as much as one in open space, while the penalty keeps preferring free space,
    which is what 50,000 collision-free steps need.

    The forward term ``forward_reward * (1 - turn_fraction)`` (``turn_fraction = |omega| / omega_max``
    of the step, in [0, 1]) is our decision, measured in docs/results.md. Without it every
    collision-free step earns at most 0, so spinning on the spot (always the sharpest turn, a circle
    of radius 3.8 units) is an optimal policy that passes the 50,000-step test without ever moving,
    and a collision, which only ends a stream of zeros, costs little more than the -1 itself. A
    positive reward for moving ahead makes staying alive *and* moving worth ``~forward_reward /
    (1 - gamma)``, which a collision forfeits.
    """
    if collided:
        return -1.0
    ahead = forward_reward * (1.0 - turn_fraction)
    if mode == "penalty":
        return max(-1.0, min(1.0, ahead - min(potential_after, 1.0)))
    return max(-1.0, min(1.0, ahead + potential_before - potential_after))


def goal_seeking_reward(distance_before: float, distance_after: float, speed: float, reached: bool) -> float:
    """Goal-seeking reward (spec §7; among the lost paper eqs. 32-36): +1 at the goal, else the attractive term.

    ``(d_g(t) - d_g(t+1)) / v``, the attractive-potential difference scaled by the forward speed
    ``v`` (map units per step), so that it lies in ``[-1, 1]`` (clipped for safety).
    """
    if reached:
        return 1.0
    return max(-1.0, min(1.0, (distance_before - distance_after) / speed))


def navigation_reward(
    distance_before: float,
    distance_after: float,
    speed: float,
    potential_before: float,
    potential_after: float,
    *,
    reached: bool,
    collided: bool,
    mode: str = "penalty",
) -> float:
    """Combined navigation reward [decision]: +1 at the goal, -1 on collision, else the sum of the
    goal-seeking and avoidance terms, clipped to ``[-1, 1]``.

    The paper trains the two modules apart and never rewards the combined task; this reward is for
    algorithms that learn navigation end to end.
    """
    if collided:
        return -1.0
    if reached:
        return 1.0
    attract = goal_seeking_reward(distance_before, distance_after, speed, False)
    repel = avoidance_reward(potential_before, potential_after, False, mode=mode)
    return max(-1.0, min(1.0, attract + repel))


# --------------------------------------------------------------------------------------------------
# Validation helpers; every message names the option.


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _nonnegative(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return float(value)


def _degrees_tuple(name: str, values: Any, *, lo: float, hi: float) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of angles in degrees, got {values!r}") from None
    if not out:
        raise ValueError(f"{name} must not be empty")
    for v in out:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} entries must be finite degrees in [{lo}, {hi}], got {values!r}")
    return out


class RobotEnv(gym.Env):
    """Shared machinery of the three tasks: world, robot, sensors, start and goal handling.

    Subclasses define the observation (:meth:`_observe`, :meth:`_observation_space`) and the
    reward/termination rule (:meth:`_outcome`). All lengths are map units (cm), one step is one
    second, angles are radians except options ending in degrees.

    Args:
        world: a shipped world name (``"open"``, ``"simple"``, ``"complex"``, ``"maze"``), a path
            to a world file, or a :class:`~rnql_envs.world.World`.

    Keyword Args:
        start: ``"random"`` (a collision-free pose drawn from ``self.np_random`` with the body at
            least ``safe_distance`` from every obstacle), a named start of the world, or a pose
            ``(x, y, theta)`` with theta in radians.
        goal: a named goal of the world, a point ``(x, y)``, or None for the world's default goal.
        max_episode_steps: truncate after this many steps inside :meth:`step` itself (for the
            wrapper-free fast path; ``gymnasium.make``'s own ``max_episode_steps`` adds a
            ``TimeLimit`` instead). None: never truncate here.
        render_mode: None, ``"rgb_array"`` or ``"human"`` (needs pygame: ``pip install
            "torchrl-rnql[render]"``).
        num_sensors: number of range sensors spread evenly over ``[-90, 90]`` degrees; ignored
            when ``sensor_angles`` is given (they must agree if both are).
        sensor_angles: sensor directions relative to the heading, degrees
            (default ``(-90, -45, 0, 45, 90)``).
        sensor_range: d_max, map units (default 40).
        sensor_beam_radius: 0 for ideal rays (default); a positive radius makes each sensor a
            beam of that half-width (see :class:`~rnql_envs.robot.RangeSensor`), map units.
        speed: forward speed v, map units per step (default 2).
        actions: heading change per step of each discrete action, degrees, each in [-90, 90]
            (default ``(-30, -15, 0, 15, 30)``).
        safe_distance: d_s of the switching function (eq. 9) and the clearance of random starts,
            map units (default 15).
        continuous: if True the action is ``[u_left, u_right]`` in ``Box(-1, 1, (2,), float32)``
            (clipped to it), the wheel speeds as fractions of ``max_wheel_speed``:
            ``w = u * max_wheel_speed`` rad/s. A normalised box is what SB3 and gymnasium's
            checker recommend. If False (default) the action is ``Discrete(len(actions))``.
        max_wheel_speed: wheel speed of ``u = 1``, rad/s (default: the largest wheel speed any
            discrete action needs, so every discrete action is also a continuous one).
        goal_radius: the goal is reached within this distance of its centre, map units (default 5).
        repulsive_gain: k of :func:`repulsive_potential` (default 100).
        influence_distance: d0 of :func:`repulsive_potential`, map units (default: sensor_range).
        repulsive_mode: ``"penalty"`` or ``"difference"``, see :func:`avoidance_reward`.
        forward_reward: reward of a straight step in the avoidance reward, scaled by
            ``1 - |omega| / omega_max`` (default 0.1); see :func:`avoidance_reward`.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}

    def __init__(
        self,
        world: str | Path | World = "simple",
        *,
        start: str | Sequence[float] = _RANDOM,
        goal: str | Sequence[float] | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        num_sensors: int | None = None,
        sensor_angles: Sequence[float] | None = None,
        sensor_range: float = 40.0,
        sensor_beam_radius: float = 0.0,
        speed: float = 2.0,
        actions: Sequence[float] = DEFAULT_ACTIONS,
        safe_distance: float = 15.0,
        continuous: bool = False,
        max_wheel_speed: float | None = None,
        goal_radius: float = 5.0,
        repulsive_gain: float = 100.0,
        influence_distance: float | None = None,
        repulsive_mode: str = "penalty",
        forward_reward: float = 0.1,
    ) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode

        if isinstance(world, World):
            self.world = world
        elif isinstance(world, (str, Path)):
            self.world = World.load(world)
        else:
            raise TypeError(f"world must be a world name, a path or a World, got {type(world).__name__}")

        if sensor_angles is None:
            if num_sensors is None:
                angles = DEFAULT_SENSOR_ANGLES
            else:
                if isinstance(num_sensors, bool) or not isinstance(num_sensors, (int, np.integer)) or num_sensors < 1:
                    raise ValueError(f"num_sensors must be a positive int, got {num_sensors!r}")
                angles = (0.0,) if num_sensors == 1 else tuple(np.linspace(-90.0, 90.0, int(num_sensors)).tolist())
        else:
            angles = _degrees_tuple("sensor_angles", sensor_angles, lo=-180.0, hi=180.0)
            if num_sensors is not None and num_sensors != len(angles):
                raise ValueError(f"num_sensors={num_sensors!r} disagrees with {len(angles)} sensor_angles")
        self.sensor_range = _positive("sensor_range", sensor_range)
        self.speed = _positive("speed", speed)
        # A step longer than the body's width could jump across a thin wall between two queries.
        if self.speed > 6.0:
            raise ValueError(f"speed must be at most 6 map units per step (the body's width), got {speed!r}")
        self.actions_deg = _degrees_tuple("actions", actions, lo=-90.0, hi=90.0)
        self.safe_distance = _nonnegative("safe_distance", safe_distance)
        self.goal_radius = _positive("goal_radius", goal_radius)
        self.repulsive_gain = _nonnegative("repulsive_gain", repulsive_gain)
        self.influence_distance = self.sensor_range if influence_distance is None else _positive("influence_distance", influence_distance)
        if repulsive_mode not in ("penalty", "difference"):
            raise ValueError(f"repulsive_mode must be 'penalty' or 'difference', got {repulsive_mode!r}")
        self.repulsive_mode = repulsive_mode
        self.forward_reward = _nonnegative("forward_reward", forward_reward)
        self._turn_fraction = 0.0
        if not isinstance(continuous, (bool, np.bool_)):
            raise ValueError(f"continuous must be a bool, got {continuous!r}")
        self.continuous = bool(continuous)
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)

        self.drive = DifferentialDrive()
        self.body = RobotBody()
        self.sensor = RangeSensor(angles, self.sensor_range, self.body, beam_radius=_nonnegative("sensor_beam_radius", sensor_beam_radius))
        self.space = self.world.build_space()
        # The goal marker is a pymunk sensor shape with its own category: visible to anything that
        # inspects the space, invisible to rays and the collision test (pymunk 7 queries return
        # sensors, so the category mask is what keeps them out).
        self._goal_body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self._goal_marker = pymunk.Circle(self._goal_body, self.goal_radius)
        self._goal_marker.sensor = True
        self._goal_marker.filter = pymunk.ShapeFilter(categories=ShapeCategory.GOAL)
        self.space.add(self._goal_body, self._goal_marker)

        # (v, omega) per discrete action; the wheels realise it through the inverse model.
        self._action_table = tuple((self.speed, math.radians(a) / self.drive.dt) for a in self.actions_deg)
        self.wheel_speed_table = tuple(self.drive.wheel_speeds(v, w) for v, w in self._action_table)
        max_omega = max(abs(w) for _, w in self._action_table) or 1.0
        self._inv_max_omega = 1.0 / max_omega
        self._turn_fraction_table = tuple(abs(w) / max_omega for _, w in self._action_table)
        needed = max(max(abs(wl), abs(wr)) for wl, wr in self.wheel_speed_table)
        self.max_wheel_speed = needed if max_wheel_speed is None else _positive("max_wheel_speed", max_wheel_speed)
        if self.continuous:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        else:
            self.action_space = spaces.Discrete(len(self.actions_deg))
        self.observation_space = self._observation_space()

        self._start_spec = self._parse_start(start, "start")
        self._goal_spec = self._parse_goal(goal, "goal")
        if self._goal_spec is None and self.requires_goal:
            raise ValueError(f"world {self.world.name!r} has no goals; pass goal=(x, y)")

        self._inv_diagonal = 1.0 / self.world.diagonal
        self.pose = (0.0, 0.0, 0.0)
        self.goal: tuple[float, float] | None = None
        self.steps = 0
        self._fractions: list[float] = [1.0] * len(self.sensor)
        self._potential = 0.0
        self._distance = math.nan
        self._renderer = None
        self._viewer = None
        self.trajectory: list[tuple[float, float, float]] = []

    # ------------------------------------------------------------------------------ subclass API
    requires_goal = False
    """Whether the task needs a goal (GoalSeeking and Navigation do)."""

    def _observation_space(self) -> spaces.Box:
        raise NotImplementedError

    def _observe(self) -> np.ndarray:
        raise NotImplementedError

    def _outcome(self, collided: bool, reached: bool, potential_before: float, distance_before: float) -> tuple[float, bool]:
        """``(reward, terminated)`` of the step just taken."""
        raise NotImplementedError

    # ------------------------------------------------------------------------------ start and goal
    def _parse_start(self, start: Any, name: str):
        if isinstance(start, str):
            if start == _RANDOM:
                return _RANDOM
            return self.world.start(start)
        try:
            x, y, theta = (float(v) for v in start)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be 'random', a named start of world {self.world.name!r} "
                             f"({', '.join(self.world.starts) or 'none'}) or (x, y, theta), got {start!r}") from None
        if not all(map(math.isfinite, (x, y, theta))):
            raise ValueError(f"{name} must be finite, got {start!r}")
        if self._collides(x, y, theta):
            raise ValueError(f"{name} {start!r}: the robot body there touches an obstacle or a wall of world {self.world.name!r}")
        return (x, y, wrap_angle(theta))

    def _parse_goal(self, goal: Any, name: str):
        if goal is None:
            return self.world.goal() if self.world.default_goal is not None else None
        if isinstance(goal, str):
            return self.world.goal(goal)
        try:
            x, y = (float(v) for v in goal)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be None, a named goal of world {self.world.name!r} "
                             f"({', '.join(self.world.goals) or 'none'}) or (x, y), got {goal!r}") from None
        if not (0 < x < self.world.width and 0 < y < self.world.height):
            raise ValueError(f"{name} {goal!r} is outside the {self.world.width} x {self.world.height} arena")
        if self.space.point_query_nearest((x, y), 0.0, OBSTACLE_FILTER) is not None:
            raise ValueError(f"{name} {goal!r} lies inside an obstacle of world {self.world.name!r}")
        return (x, y)

    def _collides(self, x: float, y: float, theta: float) -> bool:
        # Leaving the arena counts as a collision even in a world without walls.
        if not (0.0 < x < self.world.width and 0.0 < y < self.world.height):
            return True
        return self.body.collides(self.space, x, y, theta)

    def _random_start(self) -> tuple[float, float, float]:
        rng = self.np_random
        margin = self.body.circumradius + self.safe_distance
        w, h = self.world.width, self.world.height
        if w <= 2 * margin or h <= 2 * margin:
            raise RuntimeError(f"world {self.world.name!r} is too small for random starts with safe_distance={self.safe_distance}")
        for _ in range(10000):
            # The margin from the arena's edges also keeps the robot inside a world without walls.
            x = float(rng.uniform(margin, w - margin))
            y = float(rng.uniform(margin, h - margin))
            if self.space.point_query_nearest((x, y), margin, OBSTACLE_FILTER) is not None:
                continue
            if self.goal is not None and math.hypot(x - self.goal[0], y - self.goal[1]) <= self.goal_radius + 2 * self.speed:
                continue
            return (x, y, float(rng.uniform(-math.pi, math.pi)))
        raise RuntimeError(f"no start pose with {self.safe_distance} units of clearance found in world {self.world.name!r}")

    def _set_goal(self, goal: tuple[float, float] | None) -> None:
        self.goal = goal
        if goal is not None:
            self._goal_body.position = goal
            self.space.reindex_shapes_for_body(self._goal_body)

    # ------------------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options`` may hold ``"start"`` (as the ``start`` kwarg) and
        ``"goal"`` (as the ``goal`` kwarg) to override them for this episode only."""
        super().reset(seed=seed)
        options = {} if options is None else options
        unknown = set(options) - {"start", "goal"}
        if unknown:
            raise ValueError(f"reset options may hold 'start' and 'goal' only, got {sorted(unknown)}")
        goal = self._parse_goal(options["goal"], "options['goal']") if options.get("goal") is not None else self._goal_spec
        if goal is None and self.requires_goal:
            raise ValueError(f"world {self.world.name!r} has no goals; pass goal=(x, y)")
        self._set_goal(goal)
        start = self._parse_start(options["start"], "options['start']") if options.get("start") is not None else self._start_spec
        self.pose = self._random_start() if start == _RANDOM else start
        self.steps = 0
        x, y, _ = self.pose
        self._fractions = self.sensor.read_fractions(self.space, *self.pose)
        self._potential = repulsive_potential(self.ranges, self.influence_distance, self.repulsive_gain)
        self._distance = math.nan if goal is None else math.hypot(goal[0] - x, goal[1] - y)
        self.trajectory = [self.pose]
        if self.render_mode == "human":
            self.render()
        return self._observe(), self._info(False)

    def step(self, action):
        """Advance one step (one second). Raises ValueError on an action outside the action space."""
        if self.continuous:
            w_left, w_right = self._wheel_action(action)
            v, omega = self.drive.body_velocity(w_left, w_right)
            self._turn_fraction = min(1.0, abs(omega) * self._inv_max_omega)
        else:
            index = self._discrete_action(action)
            v, omega = self._action_table[index]
            self._turn_fraction = self._turn_fraction_table[index]
        x, y, theta = self.drive.advance(*self.pose, v, omega)
        self.pose = (x, y, theta)
        self.steps += 1
        collided = self._collides(x, y, theta)
        self._fractions = self.sensor.read_fractions(self.space, x, y, theta)
        potential_before, distance_before = self._potential, self._distance
        if self.repulsive_gain > 0:
            self._potential = repulsive_potential(self.ranges, self.influence_distance, self.repulsive_gain)
        goal = self.goal
        if goal is not None:
            self._distance = math.hypot(goal[0] - x, goal[1] - y)
        reached = self._distance < self.goal_radius
        reward, terminated = self._outcome(collided, reached, potential_before, distance_before)
        truncated = self.max_episode_steps is not None and self.steps >= self.max_episode_steps and not terminated
        if self.render_mode is not None:
            self.trajectory.append(self.pose)
            if self.render_mode == "human":
                self.render()
        return self._observe(), reward, terminated, truncated, self._info(collided)

    def _discrete_action(self, action) -> int:
        if isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_)):
            index = int(action)
        else:
            arr = np.asarray(action)
            if arr.size != 1 or arr.dtype.kind not in "iu":
                raise ValueError(f"invalid action {action!r} for {self.action_space}: expected an integer in [0, {self.action_space.n})")
            index = int(arr.reshape(-1)[0])
        if not 0 <= index < self.action_space.n:
            raise ValueError(f"invalid action {action!r} for {self.action_space}: expected an integer in [0, {self.action_space.n})")
        return index

    def _wheel_action(self, action) -> tuple[float, float]:
        try:
            arr = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.empty(0)
        if arr.shape != (2,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"invalid action {action!r} for {self.action_space}: expected 2 finite numbers [u_left, u_right] in [-1, 1]")
        scale = self.max_wheel_speed
        return scale * max(-1.0, min(1.0, float(arr[0]))), scale * max(-1.0, min(1.0, float(arr[1])))

    @property
    def ranges(self) -> list[float]:
        """The current range readings, map units."""
        reach = self.sensor_range
        return [f * reach for f in self._fractions]

    @property
    def heading_error(self) -> float:
        """theta_e = wrap(atan2(y_g - y, x_g - x) - theta), radians in (-pi, pi] (0 without a goal)."""
        if self.goal is None:
            return 0.0
        x, y, theta = self.pose
        return wrap_angle(math.atan2(self.goal[1] - y, self.goal[0] - x) - theta)

    def _goal_features(self) -> list[float]:
        """[theta_e / pi, d_g / D], the goal-seeking state (spec §7)."""
        return [self.heading_error / math.pi, min(self._distance * self._inv_diagonal, 1.0)]

    def _info(self, collided: bool) -> dict:
        reach = self.sensor_range
        fractions = self._fractions
        return {
            "pose": np.array(self.pose),
            "ranges": np.array(fractions) * reach,
            # numpy scalars (np.float64 is a float; np.bool_ converts like bool) so that readers
            # which need a dtype, such as TorchRL's default_info_dict_reader, take them as they are
            "min_range": np.float64(min(fractions) * reach),
            "collision": np.bool_(collided),
            "goal_distance": np.float64(self._distance),
        }

    def render(self):
        """An ``HxWx3`` uint8 frame (``rgb_array``), or draw into a pygame window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                f'You can specify the render_mode at initialization, e.g. gym.make("{self.spec.id if self.spec else "RNQL/Avoidance-v0"}", render_mode="rgb_array")'
            )
            return None
        from .rendering import HumanViewer, WorldRenderer

        if self._renderer is None:
            self._renderer = WorldRenderer(self.world)
        frame = self._renderer.frame(
            pose=self.pose, body=self.body, sensor=self.sensor, ranges=self.ranges, goal=self.goal,
            goal_radius=self.goal_radius, trajectory=self.trajectory,
        )
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            self._viewer = HumanViewer(frame.shape[1], frame.shape[0], self.metadata["render_fps"])
        self._viewer.show(frame)
        return None

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


class AvoidanceEnv(RobotEnv):
    """``RNQL/Avoidance-v0``: move among obstacles without collision, no target (spec §7).

    Observation: ``Box(0, 1, (n,), float32)``, the ranges ``d_i / d_max``.
    Action: ``Discrete(len(actions))`` heading changes, or wheel speeds if ``continuous``.
    Reward: :func:`avoidance_reward` (-1 on collision, else ``-clip(U_rep, 0, 1)`` by default).
    Terminated: on collision. ``info["goal_distance"]`` is the distance to the world's default
    goal (NaN if the world has none), for logging only.

    Constructor arguments are those of :class:`RobotEnv`; the registered default world is
    ``"simple"``, the training world of the paper.
    """

    def _observation_space(self) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(len(self.sensor),), dtype=np.float32)

    def _observe(self) -> np.ndarray:
        return np.array(self._fractions, dtype=np.float32)

    def _outcome(self, collided, reached, potential_before, distance_before):
        reward = avoidance_reward(potential_before, self._potential, collided, mode=self.repulsive_mode,
                                  turn_fraction=self._turn_fraction, forward_reward=self.forward_reward)
        return reward, collided


class GoalSeekingEnv(RobotEnv):
    """``RNQL/GoalSeeking-v0``: move to the goal, obstacles not sensed (spec §7).

    Observation: ``Box([-1, 0], [1, 1], float32)``, ``[theta_e / pi, d_g / D]`` with ``D`` the
    arena diagonal.
    Reward: :func:`goal_seeking_reward` (+1 within ``goal_radius`` of the goal, else
    ``(d_g(t) - d_g(t+1)) / v``); -1 when the body touches a wall or an obstacle.
    Terminated: at the goal, or on touching a wall or obstacle. The module is trained in the
    obstacle-free ``open`` world, where only the arena walls can be hit; ending the episode there
    keeps the robot inside the arena without giving the module a sense it does not have.
    """

    requires_goal = True

    def _observation_space(self) -> spaces.Box:
        return spaces.Box(np.array([-1.0, 0.0], dtype=np.float32), np.array([1.0, 1.0], dtype=np.float32), dtype=np.float32)

    def _observe(self) -> np.ndarray:
        return np.array(self._goal_features(), dtype=np.float32)

    def _outcome(self, collided, reached, potential_before, distance_before):
        if collided:
            return -1.0, True
        return goal_seeking_reward(distance_before, self._distance, self.speed, reached), reached

    def __init__(self, world: str | Path | World = "open", **kwargs: Any) -> None:
        kwargs.setdefault("repulsive_gain", 0.0)  # no ranges in the state: skip the potential
        super().__init__(world, **kwargs)


class NavigationEnv(RobotEnv):
    """``RNQL/Navigation-v0``: reach the goal without collision (spec §7-8).

    Observation: ``Box(low=[0]*n + [-1, 0], high=[1]*n + [1, 1], float32)``, the ranges
    ``d_i / d_max`` followed by ``[theta_e / pi, d_g / D]``.
    Reward: :func:`navigation_reward`. Terminated: at the goal or on collision.

    The switching navigator (eq. 9) splits the observation: use the avoidance module on
    ``obs[:n]`` when ``min(obs[:n]) * sensor_range < safe_distance``, else the goal-seeking module
    on ``obs[n:]``; :meth:`needs_avoidance` applies that rule.
    """

    requires_goal = True

    def _observation_space(self) -> spaces.Box:
        n = len(self.sensor)
        low = np.array([0.0] * n + [-1.0, 0.0], dtype=np.float32)
        high = np.ones(n + 2, dtype=np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def _observe(self) -> np.ndarray:
        return np.array(self._fractions + self._goal_features(), dtype=np.float32)

    def _outcome(self, collided, reached, potential_before, distance_before):
        reward = navigation_reward(
            distance_before, self._distance, self.speed, potential_before, self._potential,
            reached=reached, collided=collided, mode=self.repulsive_mode,
        )
        return reward, collided or reached

    def needs_avoidance(self, observation: np.ndarray) -> bool:
        """The switching function (eq. 9): True when the nearest reading is below safe_distance."""
        n = len(self.sensor)
        return float(np.min(observation[:n])) * self.sensor_range < self.safe_distance
