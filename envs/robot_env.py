"""The shared base of the three robot tasks: world, robot, sensors, actions, start and goal handling.

:class:`RobotEnv` is a gymnasium environment without an observation or a reward of its own; the
tasks in :mod:`rnql_envs.tasks` add them. docs/worlds.md, "Constructor options", lists the
options; the module docstring of :mod:`rnql_envs.tasks` lists the ``info`` keys.

The episode order is enforced on the unwrapped env too (docs/worlds.md, "Limits and bad input"):
:meth:`RobotEnv.step` before the first :meth:`~RobotEnv.reset`, or after a step that returned
``terminated`` (or ``truncated`` by the env's own ``max_episode_steps``), raises
``gymnasium.error.ResetNeeded``, the error gymnasium's ``OrderEnforcing`` wrapper raises for a step
before reset; an invalid action raises :class:`~rnql_envs.actions.InvalidActionError`. Either leaves
the env as it was.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from .actions import discrete_action, wheel_action
from .rewards import repulsive_potential
from .robot import OBSTACLE_FILTER, DifferentialDrive, RobotBody, ShapeCategory, wrap_angle
from .sensors import RangeSensor
from ._validate import _degrees_tuple, _nonnegative, _positive
from .world import World

__all__ = ["DEFAULT_SENSOR_ANGLES", "DEFAULT_ACTIONS", "RobotEnv"]

DEFAULT_SENSOR_ANGLES = (-90.0, -45.0, 0.0, 45.0, 90.0)
"""Sensor directions relative to the heading, degrees: SimRobot's ring (docs/worlds.md, "Range sensors")."""
DEFAULT_ACTIONS = (-30.0, -15.0, 0.0, 15.0, 30.0)
"""Heading change per step of each discrete action, degrees (docs/worlds.md, "The robot")."""

_RANDOM = "random"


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
            beam of that half-width (see :class:`~rnql_envs.sensors.RangeSensor`), map units.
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
        # Why step() must wait for reset(), or None while an episode runs.
        self._reset_needed: str | None = "before calling env.reset()"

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

    def _random_start(self, goal: tuple[float, float] | None) -> tuple[float, float, float]:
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
            if goal is not None and math.hypot(x - goal[0], y - goal[1]) <= self.goal_radius + 2 * self.speed:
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
        ``"goal"`` (as the ``goal`` kwarg) to override them for this episode only.

        Options are checked before anything changes: a reset that raises leaves the env (its
        random generator included) as it was."""
        options = {} if options is None else options
        if not isinstance(options, Mapping):
            raise ValueError(f"reset options must be a dict or None, got {options!r}")
        unknown = set(options) - {"start", "goal"}
        if unknown:
            raise ValueError(f"reset options may hold 'start' and 'goal' only, got {sorted(unknown)}")
        goal = self._parse_goal(options["goal"], "options['goal']") if options.get("goal") is not None else self._goal_spec
        if goal is None and self.requires_goal:
            raise ValueError(f"world {self.world.name!r} has no goals; pass goal=(x, y)")
        start = self._parse_start(options["start"], "options['start']") if options.get("start") is not None else self._start_spec
        saved_rng = (self._np_random, self._np_random_seed)
        try:
            super().reset(seed=seed)
            pose = self._random_start(goal) if start == _RANDOM else start
        except BaseException:
            self._np_random, self._np_random_seed = saved_rng
            raise
        self._set_goal(goal)
        self.pose = pose
        self.steps = 0
        x, y, _ = self.pose
        self._fractions = self.sensor.read_fractions(self.space, *self.pose)
        self._potential = repulsive_potential(self.ranges, self.influence_distance, self.repulsive_gain)
        self._distance = math.nan if goal is None else math.hypot(goal[0] - x, goal[1] - y)
        self.trajectory = [self.pose]
        self._reset_needed = None
        if self.render_mode == "human":
            self.render()
        return self._observe(), self._info(False)

    def step(self, action):
        """Advance one step (one second).

        Raises ``gymnasium.error.ResetNeeded`` before the first :meth:`reset` and after a step
        that returned ``terminated`` (or ``truncated`` by the env's own ``max_episode_steps``), and
        :class:`~rnql_envs.actions.InvalidActionError` on an invalid action; either changes nothing.
        """
        *out, collided = self._advance(action)
        return (*out, self._info(collided))

    def step_without_info(self, action):
        """:meth:`step` less building its ``info`` dict: ``(obs, reward, terminated, truncated)``."""
        return self._advance(action)[:4]

    def _advance(self, action):  # step(), returning ``collided`` in place of the info dict
        if self._reset_needed is not None:
            raise ResetNeeded(f"{type(self).__name__}: cannot call env.step() {self._reset_needed}")
        if self.continuous:
            u_left, u_right = wheel_action(action, self.action_space)
            v, omega = self.drive.body_velocity(u_left * self.max_wheel_speed, u_right * self.max_wheel_speed)
            self._turn_fraction = min(1.0, abs(omega) * self._inv_max_omega)
        else:
            index = discrete_action(action, self.action_space)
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
        self._end_episode(terminated, truncated, collided)
        if self.render_mode is not None:
            self.trajectory.append(self.pose)
            if self.render_mode == "human":
                self.render()
        return self._observe(), reward, terminated, truncated, collided

    def _end_episode(self, terminated: bool, truncated: bool, collided: bool) -> None:
        if terminated:
            why = "a collision" if collided else "the goal reached"
            self._reset_needed = f"after the episode terminated ({why} at step {self.steps}); call env.reset() to start a new one"
        elif truncated:
            self._reset_needed = (f"after the episode was truncated (max_episode_steps={self.max_episode_steps} reached); "
                                  "call env.reset() to start a new one")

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
        """[theta_e / pi, d_g / D], the goal-seeking state."""
        return [self.heading_error / math.pi, min(self._distance * self._inv_diagonal, 1.0)]

    def _info(self, collided: bool) -> dict:
        reach = self.sensor_range
        fractions = self._fractions
        return {
            "pose": np.array(self.pose),
            "ranges": np.multiply(fractions, reach),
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
