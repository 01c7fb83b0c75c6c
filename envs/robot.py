"""The SimRobot differential-drive robot: kinematics and body footprint.

Units follow SimRobot (docs/worlds.md, "The robot"): lengths in map units (cm), time in steps
(one step = 1 s), angles in radians unless a name ends in ``_deg``. A pose is ``(x, y, theta)``
with ``theta = 0`` along +x and counter-clockwise positive, wrapped to ``(-pi, pi]``.

Nothing here knows about tasks or rewards; :mod:`rnql_envs.sensors` reads ranges from the pymunk
space that :mod:`rnql_envs.world` builds, and :mod:`rnql_envs.tasks` turns poses and ranges into
observations and rewards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag

import numpy as np
import pymunk

from ._queries import SpaceQueries

__all__ = [
    "WHEEL_RADIUS",
    "HALF_AXLE",
    "STEP_SECONDS",
    "BODY_LENGTH",
    "BODY_WIDTH",
    "ShapeCategory",
    "OBSTACLE_FILTER",
    "wrap_angle",
    "DifferentialDrive",
    "RobotBody",
]

WHEEL_RADIUS = 1.0
"""Wheel radius R of SimRobot, map units."""
HALF_AXLE = 3.0
"""Half the distance between the driven wheels, l, map units."""
STEP_SECONDS = 1.0
"""Duration of one environment step (SimRobot's simulation step), seconds."""
BODY_LENGTH = 8.0
"""Body extent along the heading, map units."""
BODY_WIDTH = 6.0
"""Body extent across the heading (the axle direction), map units."""


class ShapeCategory(IntFlag):
    """pymunk collision categories of the shapes in a world's space.

    Rays and the collision test see only :attr:`OBSTACLE` shapes (walls included). Goal markers are
    pymunk *sensor* shapes, which pymunk 7 queries return too, so they get their own category and
    are filtered out by mask rather than by the sensor flag.
    """

    OBSTACLE = 0b001
    GOAL = 0b010
    ROBOT = 0b100


OBSTACLE_FILTER = pymunk.ShapeFilter(categories=ShapeCategory.ROBOT, mask=ShapeCategory.OBSTACLE)
"""Query filter that sees obstacles and walls only (not the robot, goals or sensors)."""


def wrap_angle(angle: float) -> float:
    """Wrap an angle in radians to ``(-pi, pi]``."""
    wrapped = math.remainder(angle, math.tau)  # in [-pi, pi]
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class DifferentialDrive:
    """Differential-drive kinematics with SimRobot's constants (docs/worlds.md, "The robot").

    The forward model maps wheel angular speeds ``(w_left, w_right)`` (rad/s) to the body's forward
    speed ``v = R (w_right + w_left) / 2`` (map units/s) and turn rate
    ``omega = R (w_right - w_left) / (2 l)`` (rad/s). The inverse model is
    ``w_{left,right} = (v -/+ l omega) / R``.

    :meth:`integrate` holds the wheel speeds constant for one step and integrates exactly (an arc of
    radius ``v / omega``, or a straight line when ``omega == 0``). SimRobot itself uses forward Euler;
    the exact arc removes the step-size error without changing the geometry of a heading-change
    action (the heading changes by exactly ``omega * dt``).

    Args:
        wheel_radius: R, map units.
        half_axle: l, map units.
        dt: step duration, seconds.
    """

    wheel_radius: float = WHEEL_RADIUS
    half_axle: float = HALF_AXLE
    dt: float = STEP_SECONDS

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "half_axle", "dt"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"DifferentialDrive.{name} must be a positive finite number, got {value!r}")

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """Inverse model: wheel speeds (rad/s) giving forward speed ``v`` and turn rate ``omega``."""
        return (
            (v - self.half_axle * omega) / self.wheel_radius,
            (v + self.half_axle * omega) / self.wheel_radius,
        )

    def body_velocity(self, w_left: float, w_right: float) -> tuple[float, float]:
        """Forward model: ``(v, omega)`` in map units/s and rad/s from wheel speeds in rad/s."""
        r = self.wheel_radius
        return r * (w_right + w_left) * 0.5, r * (w_right - w_left) / (2.0 * self.half_axle)

    def integrate(self, x: float, y: float, theta: float, w_left: float, w_right: float) -> tuple[float, float, float]:
        """The pose after one step of constant wheel speeds (exact arc or line)."""
        v, omega = self.body_velocity(w_left, w_right)
        return self.advance(x, y, theta, v, omega)

    def advance(self, x: float, y: float, theta: float, v: float, omega: float) -> tuple[float, float, float]:
        """The pose after one step at constant ``(v, omega)``; the closed form of the unicycle model.

        ``x' = x + v/omega (sin(theta + omega dt) - sin theta)``,
        ``y' = y - v/omega (cos(theta + omega dt) - cos theta)``, ``theta' = theta + omega dt``.
        """
        dt = self.dt
        dtheta = omega * dt
        if abs(dtheta) < 1e-9:
            # The straight-line limit; the arc formula divides by omega.
            return x + v * dt * math.cos(theta), y + v * dt * math.sin(theta), theta
        radius = v / omega
        new_theta = theta + dtheta
        return (
            x + radius * (math.sin(new_theta) - math.sin(theta)),
            y - radius * (math.cos(new_theta) - math.cos(theta)),
            wrap_angle(new_theta),
        )


class RobotBody:
    """The robot's rectangular footprint and its collision test against a world's space.

    The body is a ``length x width`` rectangle centred on the pose, its long side along the heading.
    It lives on a pymunk kinematic body that is *not* added to any space: ``Space.shape_query``
    transforms it to the current pose itself, so moving the robot costs two attribute writes.

    Args:
        length: extent along the heading, map units.
        width: extent across the heading, map units.
    """

    def __init__(self, length: float = BODY_LENGTH, width: float = BODY_WIDTH) -> None:
        for name, value in (("length", length), ("width", width)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"RobotBody {name} must be a positive finite number, got {value!r}")
        self.length = float(length)
        self.width = float(width)
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.shape = pymunk.Poly.create_box(self.body, (self.length, self.width))
        self.shape.filter = OBSTACLE_FILTER
        self._queries = None

    @property
    def circumradius(self) -> float:
        """Distance from the centre to a corner, map units: no body point lies farther."""
        return math.hypot(self.length, self.width) * 0.5

    def corners(self, x: float, y: float, theta: float) -> np.ndarray:
        """The four corners in world coordinates, shape ``(4, 2)``, counter-clockwise."""
        hl, hw = self.length * 0.5, self.width * 0.5
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        c, s = math.cos(theta), math.sin(theta)
        return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])

    def edge_distance(self, angle: float) -> float:
        """Distance from the centre to the body edge along ``angle`` (radians, body frame)."""
        c, s = abs(math.cos(angle)), abs(math.sin(angle))
        hl, hw = self.length * 0.5, self.width * 0.5
        return min(hl / c if c > 1e-12 else math.inf, hw / s if s > 1e-12 else math.inf)

    def collides(self, space: pymunk.Space, x: float, y: float, theta: float) -> bool:
        """Whether the body at this pose touches any obstacle or wall in ``space``."""
        queries = self._queries
        if queries is None or queries.space is not space:
            queries = self._queries = SpaceQueries(space, OBSTACLE_FILTER)
        return queries.overlaps(self.body, self.shape, x, y, theta)
