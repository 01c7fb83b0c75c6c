"""Worlds: arenas with walls, obstacles, named start poses and goals, loaded from data files.

A world file is YAML (``.yaml``/``.yml``) or JSON (``.json``). Lengths are map units (cm), headings
in the file are degrees; in Python a pose is ``(x, y, theta)`` with theta in radians. Example::

    name: example
    size: [270, 350]           # width (x) and height (y); the arena is [0, width] x [0, height]
    walls: true                # four walls on the arena's edges (default true)
    obstacles:
      - {type: rectangle, center: [90, 100], size: [60, 40], angle_deg: 0}
      - {type: circle, center: [200, 130], radius: 25}
      - {type: polygon, vertices: [[60, 260], [130, 250], [110, 300]]}   # convex, any winding
      - {type: segment, a: [0, 200], b: [150, 200], radius: 2}          # a wall of thickness 4
      - {type: polyline, points: [[10, 10], [40, 10], [40, 40]], radius: 2}
    starts:
      nav_1: {x: 96, y: 176, heading_deg: 0}
    goals:
      goal: {x: 200, y: 290}
    default_goal: goal         # optional; the first goal if omitted

Loading validates everything and raises :class:`WorldFileError` naming the file and the field:
unknown keys, missing or mistyped values, non-convex polygons, obstacles outside the arena, start
poses whose robot body overlaps an obstacle or a wall, goals inside obstacles.

The four shipped worlds (``open``, ``simple``, ``complex``, ``maze``) live in ``worlds/`` beside this
module; :meth:`World.random_obstacles` and :meth:`World.random_maze` generate worlds from a seed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pymunk
import yaml

from .robot import OBSTACLE_FILTER, RobotBody, ShapeCategory

__all__ = [
    "WORLDS_DIR",
    "WorldFileError",
    "Polygon",
    "Circle",
    "Segment",
    "World",
    "available_worlds",
]

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
"""Directory of the shipped world files."""

_WALL_THICKNESS = 10.0  # walls are boxes outside the arena, thick enough that nothing tunnels


class WorldFileError(ValueError):
    """A world file (or dict) is malformed; the message names the source and the field."""

    def __init__(self, source: str, field_name: str, problem: str) -> None:
        self.source = source
        self.field = field_name
        self.problem = problem
        super().__init__(f"{source}: {field_name}: {problem}")


@dataclass(frozen=True)
class Polygon:
    """A convex polygon obstacle; ``vertices`` counter-clockwise, map units."""

    vertices: tuple[tuple[float, float], ...]

    def to_dict(self) -> dict:
        return {"type": "polygon", "vertices": [list(v) for v in self.vertices]}


@dataclass(frozen=True)
class Circle:
    """A disc obstacle of ``radius`` around ``center``, map units."""

    center: tuple[float, float]
    radius: float

    def to_dict(self) -> dict:
        return {"type": "circle", "center": list(self.center), "radius": self.radius}


@dataclass(frozen=True)
class Segment:
    """A thick line obstacle from ``a`` to ``b``: every point within ``radius`` of the segment."""

    a: tuple[float, float]
    b: tuple[float, float]
    radius: float

    def to_dict(self) -> dict:
        return {"type": "segment", "a": list(self.a), "b": list(self.b), "radius": self.radius}


Obstacle = Polygon | Circle | Segment

_TOP_KEYS = {"name", "description", "size", "walls", "obstacles", "starts", "goals", "default_goal"}
_OBSTACLE_KEYS = {
    "polygon": ({"vertices"}, set()),
    "rectangle": ({"center", "size"}, {"angle_deg"}),
    "circle": ({"center", "radius"}, set()),
    "segment": ({"a", "b"}, {"radius"}),
    "polyline": ({"points"}, {"radius"}),
}
_DEFAULT_SEGMENT_RADIUS = 1.0


def available_worlds() -> list[str]:
    """Names of the shipped worlds, for ``World.load(name)``."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.yaml"))


# --------------------------------------------------------------------------------------------------
# Field parsing. Each helper raises WorldFileError(source, field, problem).


def _number(source: str, name: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WorldFileError(source, name, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise WorldFileError(source, name, f"must be > 0, got {value!r}")
    if nonnegative and value < 0:
        raise WorldFileError(source, name, f"must be >= 0, got {value!r}")
    return float(value)


def _point(source: str, name: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise WorldFileError(source, name, f"expected a point [x, y], got {value!r}")
    return (_number(source, f"{name}[0]", value[0]), _number(source, f"{name}[1]", value[1]))


def _mapping(source: str, name: str, value: Any) -> Mapping:
    if not isinstance(value, Mapping):
        raise WorldFileError(source, name, f"expected a mapping, got {type(value).__name__}")
    return value


def _check_keys(source: str, name: str, value: Mapping, required: set, optional: set) -> None:
    unknown = sorted(set(value) - required - optional)
    if unknown:
        allowed = ", ".join(sorted(required | optional))
        raise WorldFileError(source, f"{name}.{unknown[0]}", f"unknown key (allowed: {allowed})")
    missing = sorted(required - set(value))
    if missing:
        raise WorldFileError(source, f"{name}.{missing[0]}", "missing required key")


def _convex_ccw(source: str, name: str, vertices: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """Validate a simple convex polygon and return it counter-clockwise."""
    n = len(vertices)
    if n < 3:
        raise WorldFileError(source, name, f"a polygon needs at least 3 vertices, got {n}")
    pts = np.asarray(vertices, dtype=np.float64)
    edges = np.roll(pts, -1, axis=0) - pts
    if np.any(np.hypot(edges[:, 0], edges[:, 1]) < 1e-9):
        raise WorldFileError(source, name, "polygon has repeated consecutive vertices")
    nxt = np.roll(edges, -1, axis=0)
    cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    scale = float(np.max(np.abs(edges))) ** 2
    if not (np.all(cross > 1e-12 * scale) or np.all(cross < -1e-12 * scale)):
        raise WorldFileError(source, name, "polygon is not convex (or has collinear vertices); split it into convex parts")
    # Same-sign turns can still wind twice (a pentagram); a simple convex polygon turns once.
    turning = np.arctan2(cross, np.sum(edges * nxt, axis=1)).sum()
    if abs(abs(turning) - 2 * math.pi) > 1e-6:
        raise WorldFileError(source, name, "polygon is self-intersecting, not convex")
    ordered = [tuple(map(float, p)) for p in pts]
    if cross[0] < 0:
        ordered.reverse()
    return tuple(ordered)


def _parse_obstacle(source: str, name: str, raw: Any) -> list[Obstacle]:
    raw = _mapping(source, name, raw)
    kind = raw.get("type")
    if kind not in _OBSTACLE_KEYS:
        raise WorldFileError(source, f"{name}.type", f"expected one of {sorted(_OBSTACLE_KEYS)}, got {kind!r}")
    required, optional = _OBSTACLE_KEYS[kind]
    _check_keys(source, name, raw, required | {"type"}, optional)
    if kind == "polygon":
        verts = raw["vertices"]
        if not isinstance(verts, (list, tuple)):
            raise WorldFileError(source, f"{name}.vertices", "expected a list of points")
        points = [_point(source, f"{name}.vertices[{i}]", v) for i, v in enumerate(verts)]
        return [Polygon(_convex_ccw(source, f"{name}.vertices", points))]
    if kind == "rectangle":
        cx, cy = _point(source, f"{name}.center", raw["center"])
        size = raw["size"]
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise WorldFileError(source, f"{name}.size", f"expected [width, height], got {size!r}")
        w = _number(source, f"{name}.size[0]", size[0], positive=True)
        h = _number(source, f"{name}.size[1]", size[1], positive=True)
        angle = math.radians(_number(source, f"{name}.angle_deg", raw.get("angle_deg", 0.0)))
        c, s = math.cos(angle), math.sin(angle)
        corners = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
        return [Polygon(tuple((cx + c * px - s * py, cy + s * px + c * py) for px, py in corners))]
    if kind == "circle":
        center = _point(source, f"{name}.center", raw["center"])
        return [Circle(center, _number(source, f"{name}.radius", raw["radius"], positive=True))]
    radius = _number(source, f"{name}.radius", raw.get("radius", _DEFAULT_SEGMENT_RADIUS), nonnegative=True)
    if kind == "segment":
        a = _point(source, f"{name}.a", raw["a"])
        b = _point(source, f"{name}.b", raw["b"])
        if a == b:
            raise WorldFileError(source, name, "segment has zero length")
        return [Segment(a, b, radius)]
    pts = raw["points"]
    if not isinstance(pts, (list, tuple)) or len(pts) < 2:
        raise WorldFileError(source, f"{name}.points", "expected a list of at least 2 points")
    points = [_point(source, f"{name}.points[{i}]", p) for i, p in enumerate(pts)]
    out = []
    for i, (a, b) in enumerate(zip(points, points[1:])):
        if a == b:
            raise WorldFileError(source, f"{name}.points[{i + 1}]", "repeats the previous point")
        out.append(Segment(a, b, radius))
    return out


def _extent(ob: Obstacle) -> tuple[float, float, float, float]:
    """Bounding box (xmin, ymin, xmax, ymax) of an obstacle."""
    if isinstance(ob, Polygon):
        xs, ys = zip(*ob.vertices)
        return min(xs), min(ys), max(xs), max(ys)
    if isinstance(ob, Circle):
        (x, y), r = ob.center, ob.radius
        return x - r, y - r, x + r, y + r
    r = ob.radius
    return min(ob.a[0], ob.b[0]) - r, min(ob.a[1], ob.b[1]) - r, max(ob.a[0], ob.b[0]) + r, max(ob.a[1], ob.b[1]) + r


# --------------------------------------------------------------------------------------------------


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
        text = str(name_or_path)
        path = Path(text)
        if isinstance(name_or_path, Path) or path.suffix.lower() in (".yaml", ".yml", ".json") or path.exists():
            if not path.is_file():
                raise FileNotFoundError(f"world file not found: {path}")
        else:
            path = WORLDS_DIR / f"{text}.yaml"
            if not path.is_file():
                raise ValueError(
                    f"unknown world {text!r}: not a shipped world ({', '.join(available_worlds())}) "
                    "and not a path to a .yaml/.yml/.json file"
                )
        source = str(path)
        try:
            with open(path, encoding="utf-8") as fh:
                data = json.load(fh) if path.suffix.lower() == ".json" else yaml.safe_load(fh)
        except (yaml.YAMLError, json.JSONDecodeError) as exc:
            raise WorldFileError(source, "<file>", f"cannot parse: {exc}") from exc
        return cls.from_dict(data, source=source, default_name=path.stem)

    @classmethod
    def from_dict(cls, data: Any, *, source: str = "<dict>", default_name: str = "world") -> World:
        """Build and validate a world from the parsed contents of a world file."""
        data = _mapping(source, "<top level>", data)
        unknown = sorted(set(data) - _TOP_KEYS)
        if unknown:
            raise WorldFileError(source, unknown[0], f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
        if "size" not in data:
            raise WorldFileError(source, "size", "missing required key")
        size = data["size"]
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise WorldFileError(source, "size", f"expected [width, height], got {size!r}")
        width = _number(source, "size[0]", size[0], positive=True)
        height = _number(source, "size[1]", size[1], positive=True)
        walls = data.get("walls", True)
        if not isinstance(walls, bool):
            raise WorldFileError(source, "walls", f"expected true or false, got {walls!r}")
        name = data.get("name", default_name)
        if not isinstance(name, str) or not name:
            raise WorldFileError(source, "name", f"expected a non-empty string, got {name!r}")
        description = data.get("description", "")
        if not isinstance(description, str):
            raise WorldFileError(source, "description", "expected a string")

        raw_obstacles = data.get("obstacles") or []
        if not isinstance(raw_obstacles, (list, tuple)):
            raise WorldFileError(source, "obstacles", "expected a list")
        obstacles: list[Obstacle] = []
        origin: list[int] = []
        for i, raw in enumerate(raw_obstacles):
            parts = _parse_obstacle(source, f"obstacles[{i}]", raw)
            obstacles.extend(parts)
            origin.extend([i] * len(parts))

        starts = {}
        for key, raw in _mapping(source, "starts", data.get("starts") or {}).items():
            fname = f"starts.{key}"
            raw = _mapping(source, fname, raw)
            _check_keys(source, fname, raw, {"x", "y"}, {"heading_deg"})
            heading = math.radians(_number(source, f"{fname}.heading_deg", raw.get("heading_deg", 0.0)))
            starts[str(key)] = (
                _number(source, f"{fname}.x", raw["x"]),
                _number(source, f"{fname}.y", raw["y"]),
                math.atan2(math.sin(heading), math.cos(heading)),
            )
        goals = {}
        for key, raw in _mapping(source, "goals", data.get("goals") or {}).items():
            fname = f"goals.{key}"
            raw = _mapping(source, fname, raw)
            _check_keys(source, fname, raw, {"x", "y"}, set())
            goals[str(key)] = (_number(source, f"{fname}.x", raw["x"]), _number(source, f"{fname}.y", raw["y"]))
        default_goal = data.get("default_goal", next(iter(goals), None))
        if default_goal is not None and default_goal not in goals:
            raise WorldFileError(source, "default_goal", f"{default_goal!r} is not one of goals ({', '.join(goals) or 'none'})")
        return cls(
            name=name,
            width=width,
            height=height,
            walls=walls,
            obstacles=tuple(obstacles),
            starts=starts,
            goals=goals,
            default_goal=default_goal,
            description=description,
            source=source,
            obstacle_origin=tuple(origin),
        )

    def __post_init__(self) -> None:
        if not self.obstacle_origin:
            object.__setattr__(self, "obstacle_origin", tuple(range(len(self.obstacles))))
        self._validate()

    def _validate(self) -> None:
        src = self.source
        for i, ob in enumerate(self.obstacles):
            xmin, ymin, xmax, ymax = _extent(ob)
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
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["size"] = [self.width, self.height]
        out["walls"] = self.walls
        out["obstacles"] = [ob.to_dict() for ob in self.obstacles]
        out["starts"] = {
            k: {"x": x, "y": y, "heading_deg": round(math.degrees(t), 9)} for k, (x, y, t) in self.starts.items()
        }
        out["goals"] = {k: {"x": x, "y": y} for k, (x, y) in self.goals.items()}
        if self.default_goal is not None:
            out["default_goal"] = self.default_goal
        return out

    def save(self, path: str | Path) -> Path:
        """Write the world file (JSON for ``.json``, YAML otherwise)."""
        path = Path(path)
        data = self.to_dict()
        text = json.dumps(data, indent=2) if path.suffix.lower() == ".json" else yaml.safe_dump(data, sort_keys=False)
        path.write_text(text, encoding="utf-8")
        return path

    # ---------------------------------------------------------------------------------- generators
    @classmethod
    def random_obstacles(
        cls,
        seed: int,
        *,
        width: float = 270.0,
        height: float = 350.0,
        num_obstacles: int = 10,
        min_gap: float = 30.0,
        size_range: tuple[float, float] = (15.0, 45.0),
        num_starts: int = 4,
        goal_clearance: tuple[float, float] = (40.0, 80.0),
    ) -> World:
        """A random field of convex obstacles (rectangles, circles, polygons) from ``seed``.

        Obstacles are placed by rejection so that the bounding circles of any two are at least
        ``min_gap`` apart, and at least ``min_gap`` from the walls: every corridor is at least
        ``min_gap`` wide. Fewer than ``num_obstacles`` may fit. Starts ``start_1..start_n`` have
        the robot body at least 15 units from everything; the goal ``goal`` has a clearance in
        ``goal_clearance`` when such a point is found (else the freest point tried).

        Args:
            seed: the generator's seed; the same seed gives the same world.
            width, height: arena size, map units.
            num_obstacles: obstacles to try to place.
            min_gap: minimum free gap between obstacles and from the walls, map units.
            size_range: (min, max) obstacle diameter, map units.
            num_starts: named start poses to generate.
            goal_clearance: (min, max) goal distance from the nearest obstacle or wall.
        """
        _check_generator_args(width, height, min_gap, size_range)
        if not (isinstance(num_obstacles, int) and num_obstacles >= 0):
            raise ValueError(f"num_obstacles must be a non-negative int, got {num_obstacles!r}")
        rng = np.random.default_rng(seed)
        lo, hi = size_range
        placed: list[tuple[float, float, float]] = []  # bounding circles (x, y, r)
        obstacles: list[Obstacle] = []
        for _ in range(200 * max(num_obstacles, 1)):
            if len(obstacles) >= num_obstacles:
                break
            r = 0.5 * rng.uniform(lo, hi)
            margin = min_gap + r
            if width - 2 * margin <= 0 or height - 2 * margin <= 0:
                continue
            x, y = rng.uniform(margin, width - margin), rng.uniform(margin, height - margin)
            if any(math.hypot(x - px, y - py) < r + pr + min_gap for px, py, pr in placed):
                continue
            kind = rng.integers(3)
            if kind == 0:
                obstacles.append(Circle((float(x), float(y)), float(r)))
            elif kind == 1:
                a0 = rng.uniform(0, math.pi)
                aspect = rng.uniform(math.radians(25), math.radians(65))  # corner angle from the centre
                angles = [a0 + aspect, a0 + math.pi - aspect, a0 + math.pi + aspect, a0 + 2 * math.pi - aspect]
                obstacles.append(Polygon(tuple((float(x + r * math.cos(a)), float(y + r * math.sin(a))) for a in angles)))
            else:
                k = int(rng.integers(3, 7))
                # Vertices on the bounding circle at sorted angles with a minimum spacing are convex.
                gaps = rng.uniform(0.5, 1.5, size=k)
                angles = rng.uniform(0, math.tau) + np.cumsum(gaps / gaps.sum() * math.tau)
                obstacles.append(Polygon(tuple((float(x + r * math.cos(a)), float(y + r * math.sin(a))) for a in angles)))
            placed.append((x, y, r))
        base = cls(name=f"random_obstacles_{seed}", width=width, height=height, obstacles=tuple(obstacles),
                   source=f"<generated random_obstacles seed={seed}>")
        return base._with_random_starts_and_goal(rng, num_starts, goal_clearance)

    @classmethod
    def random_maze(
        cls,
        seed: int,
        *,
        width: float = 270.0,
        height: float = 350.0,
        rows: int = 5,
        cols: int = 4,
        wall_radius: float = 1.5,
        num_starts: int = 4,
    ) -> World:
        """A random perfect maze on a ``rows x cols`` grid of cells, from ``seed``.

        The passages are carved by a randomised depth-first search, so every cell is reachable and
        there is exactly one path between two cells. Interior walls are segments of half-thickness
        ``wall_radius``. With the defaults a cell is 67.5 x 70 units. Starts ``start_1..start_n``
        are cell centres (heading 0); the goal ``goal`` is the centre of the cell farthest (in
        moves) from the first start.
        """
        _check_generator_args(width, height, 0.0, (1.0, 1.0))
        for name, value in (("rows", rows), ("cols", cols)):
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        cw, ch = width / cols, height / rows
        if not (isinstance(wall_radius, (int, float)) and 0 <= wall_radius and min(cw, ch) - 2 * wall_radius > 2 * RobotBody().circumradius + 10):
            raise ValueError(f"wall_radius {wall_radius!r} leaves cells of {cw:.1f} x {ch:.1f} too narrow for the robot")
        rng = np.random.default_rng(seed)
        open_edges: set[frozenset] = set()
        visited = {(0, 0)}
        stack = [(0, 0)]
        while stack:
            r, c = stack[-1]
            nbrs = [(r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
                    if 0 <= r + dr < rows and 0 <= c + dc < cols and (r + dr, c + dc) not in visited]
            if not nbrs:
                stack.pop()
                continue
            nxt = nbrs[int(rng.integers(len(nbrs)))]
            open_edges.add(frozenset({(r, c), nxt}))
            visited.add(nxt)
            stack.append(nxt)
        segments: list[Obstacle] = []
        for r in range(rows):
            for c in range(cols):
                if c + 1 < cols and frozenset({(r, c), (r, c + 1)}) not in open_edges:
                    x = (c + 1) * cw
                    segments.append(Segment((x, r * ch), (x, (r + 1) * ch), float(wall_radius)))
                if r + 1 < rows and frozenset({(r, c), (r + 1, c)}) not in open_edges:
                    y = (r + 1) * ch
                    segments.append(Segment((c * cw, y), ((c + 1) * cw, y), float(wall_radius)))
        corners = [(0, 0), (rows - 1, cols - 1), (rows - 1, 0), (0, cols - 1)]
        cells = corners + [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in corners]
        starts = {f"start_{i + 1}": ((c + 0.5) * cw, (r + 0.5) * ch, 0.0) for i, (r, c) in enumerate(cells[:num_starts])}
        # Breadth-first distances from cell (0, 0) pick the goal cell.
        dist = {(0, 0): 0}
        frontier = [(0, 0)]
        while frontier:
            nxt_frontier = []
            for r, c in frontier:
                for nb in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                    if nb not in dist and frozenset({(r, c), nb}) in open_edges:
                        dist[nb] = dist[(r, c)] + 1
                        nxt_frontier.append(nb)
            frontier = nxt_frontier
        gr, gc = max(dist, key=lambda cell: (dist[cell], cell))
        return cls(
            name=f"random_maze_{seed}", width=width, height=height, obstacles=tuple(segments), starts=starts,
            goals={"goal": ((gc + 0.5) * cw, (gr + 0.5) * ch)}, default_goal="goal",
            source=f"<generated random_maze seed={seed}>",
        )

    def _with_random_starts_and_goal(self, rng: np.random.Generator, num_starts: int, goal_clearance: tuple[float, float]) -> World:
        space = self.build_space()
        body = RobotBody()
        starts: dict[str, tuple[float, float, float]] = {}
        margin = body.circumradius + 15.0
        for _ in range(10000):
            if len(starts) >= num_starts:
                break
            x, y = rng.uniform(0, self.width), rng.uniform(0, self.height)
            if self.clearance(x, y, space) >= margin:
                starts[f"start_{len(starts) + 1}"] = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
        lo, hi = goal_clearance
        best, best_score = None, -math.inf
        for _ in range(5000):
            x, y = rng.uniform(0, self.width), rng.uniform(0, self.height)
            d = self.clearance(x, y, space)
            score = -max(lo - d, d - hi, 0.0)
            if score > best_score:
                best, best_score = (float(x), float(y)), score
            if score == 0.0:
                break
        return World(
            name=self.name, width=self.width, height=self.height, walls=self.walls, obstacles=self.obstacles,
            starts=starts, goals={"goal": best}, default_goal="goal", source=self.source,
        )


def _check_generator_args(width: float, height: float, min_gap: float, size_range: Sequence[float]) -> None:
    for name, value in (("width", width), ("height", height)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    if not (isinstance(min_gap, (int, float)) and math.isfinite(min_gap) and min_gap >= 0):
        raise ValueError(f"min_gap must be a non-negative finite number, got {min_gap!r}")
    if len(size_range) != 2 or not (0 < size_range[0] <= size_range[1]):
        raise ValueError(f"size_range must be (min, max) with 0 < min <= max, got {size_range!r}")
