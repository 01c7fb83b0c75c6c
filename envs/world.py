"""Worlds: arenas with walls, obstacles, named start poses and goals, and the pymunk space they build.

A :class:`World` is immutable and validated on construction. Load one from a world file
(:meth:`World.load`, format in :mod:`rnql_envs.world_file` and docs/worlds.md, "Writing a world
file"), build one from a mapping (:meth:`World.from_dict`), or generate one from a seed
(:meth:`World.random_obstacles`, :meth:`World.random_maze`, implemented in
:mod:`rnql_envs.generators`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import pymunk

from . import world_file
from .obstacles import Circle, Obstacle, Polygon, extent
from .robot import OBSTACLE_FILTER, RobotBody, ShapeCategory
from .world_file import WorldFileError

__all__ = ["World"]

_WALL_THICKNESS = 10.0  # walls are boxes outside the arena, thick enough that nothing tunnels


@dataclass(frozen=True, eq=False)
class World:
    """An arena ``[0, width] x [0, height]`` with optional walls, obstacles, named starts and goals.

    Build one with :meth:`load` (a shipped name or a path), :meth:`from_dict`, or a generator
    (:meth:`random_obstacles`, :meth:`random_maze`). Construction validates the layout.

    Attributes:
        name: the world's name.
        width, height: arena size, map units.
        walls: whether the arena edges are walls.
        obstacles: primitive obstacles (rectangles become polygons, polylines become segments).
        starts: named start poses ``(x, y, theta)``, theta in radians.
        goals: named goal points ``(x, y)``.
        default_goal: the name of the goal an environment uses when given none (or None).
        source: where the world came from (a path, or ``"<dict>"``/``"<generated ...>"``).
    """

    name: str
    width: float
    height: float
    walls: bool = True
    obstacles: tuple[Obstacle, ...] = ()
    starts: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)
    goals: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    default_goal: str | None = None
    description: str = ""
    source: str = "<dict>"
    obstacle_origin: tuple[int, ...] = ()
    """For each primitive obstacle, the index of the file entry it came from (for error messages)."""

    # ---------------------------------------------------------------------------------- loading
    @classmethod
    def load(cls, name_or_path: str | Path) -> World:
        """Load a shipped world by name (``"simple"``) or a world file by path (YAML or JSON)."""
        path = world_file.find_world_file(name_or_path)
        return cls.from_dict(world_file.read_world_file(path), source=str(path), default_name=path.stem)

    @classmethod
    def from_dict(cls, data: Any, *, source: str = "<dict>", default_name: str = "world") -> World:
        """Build and validate a world from the parsed contents of a world file."""
        return cls(**world_file.parse_world_data(data, source=source, default_name=default_name))

    def __post_init__(self) -> None:
        if not self.obstacle_origin:
            object.__setattr__(self, "obstacle_origin", tuple(range(len(self.obstacles))))
        self._validate()

    def _validate(self) -> None:
        """The layout checks: obstacles touch the arena, starts are collision-free, goals are free."""
        src = self.source
        bound = world_file.MAX_COORDINATE
        for key, value in (("size[0]", self.width), ("size[1]", self.height)):
            if not (math.isfinite(value) and 0 < value <= bound):
                raise WorldFileError(src, key, f"must be finite, > 0 and <= {bound:g} map units "
                                               f"(rnql_envs.world_file.MAX_COORDINATE), got {value!r}")
        for i, ob in enumerate(self.obstacles):
            xmin, ymin, xmax, ymax = extent(ob)
            if not all(math.isfinite(v) and abs(v) <= bound for v in (xmin, ymin, xmax, ymax)):
                raise WorldFileError(src, f"obstacles[{self.obstacle_origin[i]}]",
                                     f"extends beyond {bound:g} map units (rnql_envs.world_file.MAX_COORDINATE)")
            if xmax <= 0 or ymax <= 0 or xmin >= self.width or ymin >= self.height:
                raise WorldFileError(src, f"obstacles[{self.obstacle_origin[i]}]", "lies entirely outside the arena")
        space, owners = self._build_space()
        body = RobotBody()
        for key, (x, y, theta) in self.starts.items():
            if not (0 < x < self.width and 0 < y < self.height):
                raise WorldFileError(src, f"starts.{key}", f"({x}, {y}) is outside the arena")
            body.body.position = (x, y)
            body.body.angle = theta
            hits = space.shape_query(body.shape)
            if hits:
                what = owners.get(hits[0].shape, "a wall")
                raise WorldFileError(
                    src, f"starts.{key}",
                    f"the robot body at ({x}, {y}, {math.degrees(theta):.1f} deg) overlaps {what}",
                )
        for key, (x, y) in self.goals.items():
            if not (0 < x < self.width and 0 < y < self.height):
                raise WorldFileError(src, f"goals.{key}", f"({x}, {y}) is outside the arena")
            hit = space.point_query_nearest((x, y), 0.0, OBSTACLE_FILTER)
            if hit is not None:
                raise WorldFileError(src, f"goals.{key}", f"({x}, {y}) lies inside {owners.get(hit.shape, 'a wall')}")

    # ---------------------------------------------------------------------------------- geometry
    @property
    def diagonal(self) -> float:
        """Arena diagonal D, map units: the normaliser of the goal distance."""
        return math.hypot(self.width, self.height)

    def _build_space(self) -> tuple[pymunk.Space, dict]:
        space = pymunk.Space()
        static = space.static_body
        owners: dict = {}
        shapes = []
        if self.walls:
            t, w, h = _WALL_THICKNESS, self.width, self.height
            for box in (
                [(-t, -t), (w + t, -t), (w + t, 0), (-t, 0)],
                [(-t, h), (w + t, h), (w + t, h + t), (-t, h + t)],
                [(-t, 0), (0, 0), (0, h), (-t, h)],
                [(w, 0), (w + t, 0), (w + t, h), (w, h)],
            ):
                shapes.append(pymunk.Poly(static, box))
        for i, ob in enumerate(self.obstacles):
            if isinstance(ob, Polygon):
                shape = pymunk.Poly(static, ob.vertices)
            elif isinstance(ob, Circle):
                shape = pymunk.Circle(static, ob.radius, ob.center)
            else:
                shape = pymunk.Segment(static, ob.a, ob.b, ob.radius)
            owners[shape] = f"obstacles[{self.obstacle_origin[i]}]"
            shapes.append(shape)
        for shape in shapes:
            shape.filter = pymunk.ShapeFilter(categories=ShapeCategory.OBSTACLE)
        space.add(*shapes)
        return space, owners

    def build_space(self) -> pymunk.Space:
        """A fresh pymunk space with the walls and obstacles as static shapes.

        Every obstacle shape has category :attr:`ShapeCategory.OBSTACLE`. The space is never
        stepped; it only answers ray, point and shape queries, so it is deterministic.
        """
        return self._build_space()[0]

    def clearance(self, x: float, y: float, space: pymunk.Space | None = None) -> float:
        """Distance from a point to the nearest obstacle or wall, map units (negative inside one)."""
        space = self.build_space() if space is None else space
        hit = space.point_query_nearest((x, y), self.diagonal, OBSTACLE_FILTER)
        return self.diagonal if hit is None else float(hit.distance)

    def start(self, name: str) -> tuple[float, float, float]:
        """A named start pose ``(x, y, theta)``."""
        try:
            return self.starts[name]
        except KeyError:
            raise KeyError(f"world {self.name!r} has no start {name!r}; named starts: {', '.join(self.starts) or 'none'}") from None

    def goal(self, name: str | None = None) -> tuple[float, float]:
        """A named goal ``(x, y)``, or the default goal when ``name`` is None."""
        key = self.default_goal if name is None else name
        if key is None or key not in self.goals:
            raise KeyError(f"world {self.name!r} has no goal {name!r}; named goals: {', '.join(self.goals) or 'none'}")
        return self.goals[key]

    # ---------------------------------------------------------------------------------- saving
    def to_dict(self) -> dict:
        """The world as a world-file mapping (obstacles in primitive form, headings in degrees)."""
        return world_file.world_to_data(self)

    def save(self, path: str | Path) -> Path:
        """Write the world file (JSON for ``.json``, YAML otherwise)."""
        return world_file.write_world_file(self.to_dict(), path)

    # ---------------------------------------------------------------------------------- generators
    @classmethod
    def random_obstacles(cls, seed: int, **kwargs: Any) -> World:
        """A random field of convex obstacles from ``seed``: :func:`rnql_envs.generators.random_obstacles`."""
        from .generators import random_obstacles

        return random_obstacles(seed, **kwargs)

    @classmethod
    def random_maze(cls, seed: int, **kwargs: Any) -> World:
        """A random perfect maze from ``seed``: :func:`rnql_envs.generators.random_maze`."""
        from .generators import random_maze

        return random_maze(seed, **kwargs)
