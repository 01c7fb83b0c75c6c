"""Range sensors: a ring of rays cast from the robot's body edge into a world's pymunk space.

Readings are map units (cm); docs/worlds.md, "Range sensors", describes the model and the
``beam_radius`` option.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pymunk

from ._queries import SpaceQueries
from .robot import OBSTACLE_FILTER, RobotBody

__all__ = ["RangeSensor"]


class RangeSensor:
    """A ring of range sensors: one ray per angle, from the body edge, reading the nearest obstacle.

    Each reading is the distance (map units) from the point where the ray leaves the body to the
    first obstacle or wall along the ray, or ``max_range`` if nothing is hit within ``max_range``.
    Rays use :data:`OBSTACLE_FILTER`, so the robot itself, goal markers and any sensor shapes do
    not stop them.

    Args:
        angles_deg: sensor directions relative to the heading, degrees, counter-clockwise positive
            (SimRobot's default ring: ``(-90, -45, 0, 45, 90)``).
        max_range: d_max, map units.
        body: the footprint whose edge the rays start from.
        beam_radius: 0 (default) for ideal rays. A positive value sweeps a disc of this radius
            along each ray (pymunk's thick segment query), so a sensor sees anything within
            ``beam_radius`` of its ray: a cheap stand-in for the narrow cone of a real range
            sensor, which stops thin obstacles from slipping between the rays. The reading is
            then the distance the disc travels before it touches an obstacle.
    """

    def __init__(self, angles_deg: Sequence[float], max_range: float, body: RobotBody, beam_radius: float = 0.0) -> None:
        angles = np.asarray(angles_deg, dtype=np.float64)
        if angles.ndim != 1 or angles.size == 0 or not np.all(np.isfinite(angles)):
            raise ValueError(f"RangeSensor angles_deg must be a non-empty 1-D sequence of finite degrees, got {angles_deg!r}")
        if not (isinstance(max_range, (int, float)) and math.isfinite(max_range) and max_range > 0):
            raise ValueError(f"RangeSensor max_range must be a positive finite number, got {max_range!r}")
        self.angles_deg = tuple(float(a) for a in angles)
        if not (isinstance(beam_radius, (int, float)) and math.isfinite(beam_radius) and beam_radius >= 0):
            raise ValueError(f"RangeSensor beam_radius must be a non-negative finite number, got {beam_radius!r}")
        self.max_range = float(max_range)
        self.beam_radius = float(beam_radius)
        self.body = body
        radians = np.deg2rad(angles)
        # Per sensor, in the body frame: unit direction (ux, uy) and the edge offset r.
        self._rays = tuple(
            (math.cos(a), math.sin(a), body.edge_distance(a)) for a in radians.tolist()
        )
        self._queries: SpaceQueries | None = None

    def __len__(self) -> int:
        return len(self._rays)

    def read(self, space: pymunk.Space, x: float, y: float, theta: float) -> list[float]:
        """The ranges at this pose, map units, one per sensor in ``angles_deg`` order."""
        reach = self.max_range
        return [f * reach for f in self.read_fractions(space, x, y, theta)]

    def read_fractions(self, space: pymunk.Space, x: float, y: float, theta: float) -> list[float]:
        """The ranges as fractions ``d_i / max_range`` in ``[0, 1]`` (1 where nothing is hit).

        This is the hot path of every environment step: one ``segment_query_first`` per sensor
        (made through :class:`~rnql_envs._queries.SpaceQueries`, the same Chipmunk call without
        pymunk's per-call objects), and the normalised reading is pymunk's hit fraction ``alpha``
        itself, so it lies in ``[0, 1]`` exactly, with no division or clipping.
        """
        queries = self._queries
        if queries is None or queries.space is not space:
            queries = self._queries = SpaceQueries(space, OBSTACLE_FILTER)
        c, s = math.cos(theta), math.sin(theta)
        reach = self.max_range
        radius = self.beam_radius
        out = []
        if queries.fast:  # ray_fraction's Chipmunk call, inlined: this loop is most of a step
            first, space_ptr, flt, info, null = queries.segment_query_first_args()
            for ux, uy, offset in self._rays:
                dx = c * ux - s * uy
                dy = s * ux + c * uy
                ox = x + offset * dx
                oy = y + offset * dy
                hit = first(space_ptr, (ox, oy), (ox + reach * dx, oy + reach * dy), radius, flt, info)
                out.append(1.0 if hit == null else info.alpha)
            return out
        for ux, uy, offset in self._rays:
            dx = c * ux - s * uy
            dy = s * ux + c * uy
            ox = x + offset * dx
            oy = y + offset * dy
            out.append(queries.ray_fraction(ox, oy, ox + reach * dx, oy + reach * dy, radius))
        return out

    def ray_segments(self, x: float, y: float, theta: float, ranges: Sequence[float] | None = None) -> np.ndarray:
        """Start and end points of each ray (ending at the reading if given), shape ``(n, 2, 2)``."""
        c, s = math.cos(theta), math.sin(theta)
        lengths = [self.max_range] * len(self) if ranges is None else list(ranges)
        segments = np.empty((len(self), 2, 2))
        for i, ((ux, uy, offset), length) in enumerate(zip(self._rays, lengths)):
            dx, dy = c * ux - s * uy, s * ux + c * uy
            segments[i, 0] = (x + offset * dx, y + offset * dy)
            segments[i, 1] = (x + (offset + length) * dx, y + (offset + length) * dy)
        return segments
