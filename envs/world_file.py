"""World files: the YAML/JSON format of a world, its parsing and validation, and writing it back.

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

:func:`parse_world_data` checks the fields (unknown keys, missing or mistyped values, non-convex
polygons) and raises :class:`WorldFileError` naming the file and the field;
:class:`~rnql_envs.world.World` then checks the layout (obstacles outside the arena, start poses
whose robot body overlaps an obstacle or a wall, goals inside obstacles). The format is documented
in docs/worlds.md, "Writing a world file".

Reading is guarded (docs/worlds.md, "Limits and bad input"): a file over
:data:`MAX_WORLD_FILE_BYTES` is refused before it is parsed, the text must be UTF-8, a key may
appear once per mapping (YAML and JSON), numbers follow YAML 1.2 (``1e308``, ``5e2`` and ``1e-3`` are
floats, ``010`` is ten) and non-finite numbers are refused, and a world may have at most
:data:`MAX_OBSTACLES` obstacles. :func:`write_world_file` writes atomically.

The four shipped worlds (``open``, ``simple``, ``complex``, ``maze``) live in ``worlds/`` beside this
module.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
import yaml

from ._world_io import DuplicateKey, atomic_write, dump_yaml, load_json, load_yaml
from .obstacles import Circle, Obstacle, Polygon, Segment

if TYPE_CHECKING:  # pragma: no cover
    from .world import World

__all__ = [
    "MAX_COORDINATE",
    "MAX_OBSTACLES",
    "MAX_WORLD_FILE_BYTES",
    "WORLDS_DIR",
    "WorldFileError",
    "available_worlds",
    "find_world_file",
    "read_world_file",
    "parse_world_data",
    "parse_world_text",
    "world_to_data",
    "write_world_file",
]

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
"""Directory of the shipped world files."""

MAX_WORLD_FILE_BYTES = 1 << 20
"""The largest world file :func:`read_world_file` reads, bytes (1 MiB): checked before parsing.

The shipped worlds are under 2 KB; 1 MiB holds about 10,000 obstacles written one per line, so the
two limits agree. Loading 1 MiB of YAML takes 2-3 s; with no limit a 10.8 MB file of 200,000
obstacles took 87 s and 1.3 GB of memory."""

MAX_OBSTACLES = 10_000
"""The most obstacles a world file may describe, counted after expansion (each segment of a
polyline is one obstacle). The shipped worlds have at most 14; a random maze of 50 x 50 cells has
about 2,400 walls. Validating 10,000 obstacles takes about half a second."""

MAX_COORDINATE = 1e6
"""The largest magnitude of a number in a world (sizes, coordinates, radii, headings in degrees), map
units: 1e6 cm = 10 km. The robot moves a few map units per step (its body is 8 x 6); beyond about
1e16 a step is absorbed by float64 rounding (x + step == x), so the robot could not move yet would
earn the forward reward. At 1e6 a step is still resolved to 1e-10 map units. The shipped worlds are
under 400 wide."""

_TOP_KEYS = {"name", "description", "size", "walls", "obstacles", "starts", "goals", "default_goal"}
_OBSTACLE_KEYS = {
    "polygon": ({"vertices"}, set()),
    "rectangle": ({"center", "size"}, {"angle_deg"}),
    "circle": ({"center", "radius"}, set()),
    "segment": ({"a", "b"}, {"radius"}),
    "polyline": ({"points"}, {"radius"}),
}
_DEFAULT_SEGMENT_RADIUS = 1.0


class WorldFileError(ValueError):
    """A world file (or dict) is malformed; the message names the source and the field."""

    def __init__(self, source: str, field_name: str, problem: str) -> None:
        self.source = source
        self.field = field_name
        self.problem = problem
        super().__init__(f"{source}: {field_name}: {problem}")


def available_worlds() -> list[str]:
    """Names of the shipped worlds, for ``World.load(name)``."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.yaml"))


# --------------------------------------------------------------------------------------------------
# Reading and writing files.


def find_world_file(name_or_path: str | Path) -> Path:
    """The file of a shipped world name (``"simple"``) or of a path to a ``.yaml``/``.yml``/``.json`` file."""
    text = str(name_or_path)
    path = Path(text)
    if isinstance(name_or_path, Path) or path.suffix.lower() in (".yaml", ".yml", ".json") or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"world file not found: {path}")
        return path
    path = WORLDS_DIR / f"{text}.yaml"
    if not path.is_file():
        raise ValueError(
            f"unknown world {text!r}: not a shipped world ({', '.join(available_worlds())}) "
            "and not a path to a .yaml/.yml/.json file"
        )
    return path


def read_world_file(path: str | Path) -> Any:
    """The parsed contents of a world file (JSON for ``.json``, YAML otherwise), not yet validated.

    Raises :class:`WorldFileError` naming the file when it is larger than
    :data:`MAX_WORLD_FILE_BYTES` (checked before anything is parsed), is not UTF-8 text, cannot be
    parsed, or repeats a key within a mapping (the error names the key and its line).
    """
    path = Path(path)
    source = str(path)
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size <= MAX_WORLD_FILE_BYTES:
            # read one byte more than the cap: a file that grows (or lies about its size) is caught too
            raw = fh.read(MAX_WORLD_FILE_BYTES + 1)
            size = len(raw)
    if size > MAX_WORLD_FILE_BYTES:
        raise WorldFileError(
            source, "<file>",
            f"{size:,} bytes is over the limit of {MAX_WORLD_FILE_BYTES:,} bytes (1 MiB) for a world file "
            "(rnql_envs.world_file.MAX_WORLD_FILE_BYTES)",
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise WorldFileError(
            source, "<file>",
            f"not UTF-8 text: byte 0x{raw[exc.start]:02x} at offset {exc.start} (line {line}) {exc.reason}; "
            "a world file is YAML or JSON text in UTF-8",
        ) from None
    return parse_world_text(text, source=source, json_format=path.suffix.lower() == ".json")


def parse_world_text(text: str, *, source: str = "<text>", json_format: bool = False) -> Any:
    """The parsed contents of world-file text (JSON if ``json_format``, else YAML), not yet validated.

    The rules of :func:`read_world_file` apply, except the size limit, which is on files: duplicate
    keys are refused, YAML numbers follow YAML 1.2, a leading byte-order mark is ignored.
    """
    if len(text) > MAX_WORLD_FILE_BYTES:  # characters: at least as many bytes
        raise WorldFileError(source, "<file>", f"{len(text):,} characters is over the limit of {MAX_WORLD_FILE_BYTES:,} bytes")
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        return load_json(text) if json_format else load_yaml(text)
    except DuplicateKey as dup:
        raise WorldFileError(
            source, f"line {dup.line}", f"duplicate key {dup.key!r} (first at line {dup.first}); a key may appear once per mapping",
        ) from None
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise WorldFileError(source, "<file>", "cannot parse: " + str(exc).replace('in "<unicode string>", ', "at ")) from exc
    except RecursionError:
        raise WorldFileError(source, "<file>", "cannot parse: lists or mappings nested too deeply") from None


def write_world_file(data: Mapping, path: str | Path) -> Path:
    """Write a world-file mapping (JSON for ``.json``, YAML otherwise), atomically.

    The text goes to a temporary file beside ``path``, is flushed and fsync'ed, and replaces
    ``path`` in one rename: a crash leaves the old file or the new one, never a part. A world that
    :func:`read_world_file` would refuse (over :data:`MAX_WORLD_FILE_BYTES` or
    :data:`MAX_OBSTACLES`) raises :class:`WorldFileError` and writes nothing.
    """
    path = Path(path)
    source = str(path)
    obstacles = data.get("obstacles") or ()
    if isinstance(obstacles, (list, tuple)) and len(obstacles) > MAX_OBSTACLES:
        raise WorldFileError(source, "obstacles", f"{len(obstacles):,} obstacles is over the limit of {MAX_OBSTACLES:,}; "
                                                  "the file could not be loaded again, so nothing was written")
    if path.suffix.lower() == ".json":
        text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    else:
        text = dump_yaml(dict(data))
    raw = text.encode("utf-8")
    if len(raw) > MAX_WORLD_FILE_BYTES:
        raise WorldFileError(source, "<file>", f"{len(raw):,} bytes is over the limit of {MAX_WORLD_FILE_BYTES:,} bytes; "
                                               "the file could not be loaded again, so nothing was written")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write world file {path}: directory {path.parent} does not exist")
    # through a symbolic link, replace the file it points to (as writing to it would), not the link
    atomic_write(Path(os.path.realpath(path)) if path.is_symlink() else path, raw)
    return path


def world_to_data(world: World) -> dict:
    """A world as a world-file mapping (obstacles in primitive form, headings in degrees)."""
    out: dict[str, Any] = {"name": world.name}
    if world.description:
        out["description"] = world.description
    out["size"] = [world.width, world.height]
    out["walls"] = world.walls
    out["obstacles"] = [ob.to_dict() for ob in world.obstacles]
    out["starts"] = {
        k: {"x": x, "y": y, "heading_deg": round(math.degrees(t), 9)} for k, (x, y, t) in world.starts.items()
    }
    out["goals"] = {k: {"x": x, "y": y} for k, (x, y) in world.goals.items()}
    if world.default_goal is not None:
        out["default_goal"] = world.default_goal
    return out


# --------------------------------------------------------------------------------------------------
# Field parsing. Each helper raises WorldFileError(source, field, problem).


def _number(source: str, name: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WorldFileError(source, name, f"expected a finite number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:  # an int beyond the float range
        raise WorldFileError(source, name, "expected a finite number, got an integer too large for a float") from None
    if not math.isfinite(value):
        why = "" if math.isnan(value) else " (infinity; a number beyond +-1.8e308, such as 1e400, reads as infinity too)"
        raise WorldFileError(source, name, f"expected a finite number, got {value!r}{why}")
    if abs(value) > MAX_COORDINATE:
        raise WorldFileError(source, name, f"{value!r} is beyond the bound of {MAX_COORDINATE:g} map units "
                                           "(rnql_envs.world_file.MAX_COORDINATE: a robot step would be lost to rounding)")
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


def parse_world_data(data: Any, *, source: str = "<dict>", default_name: str = "world") -> dict[str, Any]:
    """Check the parsed contents of a world file field by field; the keyword arguments of ``World``.

    Rectangles become :class:`Polygon` s and polylines chains of :class:`Segment` s;
    ``obstacle_origin`` maps each primitive back to its file entry, for error messages.
    """
    if data is None:
        raise WorldFileError(source, "<top level>", "the file is empty; a world needs at least 'size: [width, height]'")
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
    if len(raw_obstacles) > MAX_OBSTACLES:
        raise WorldFileError(source, "obstacles", f"{len(raw_obstacles):,} obstacles is over the limit of {MAX_OBSTACLES:,} "
                                                  "(rnql_envs.world_file.MAX_OBSTACLES)")
    obstacles: list[Obstacle] = []
    origin: list[int] = []
    for i, raw in enumerate(raw_obstacles):
        points = raw.get("points") if isinstance(raw, Mapping) and raw.get("type") == "polyline" else None
        if isinstance(points, (list, tuple)) and len(obstacles) + len(points) - 1 > MAX_OBSTACLES:
            raise WorldFileError(source, f"obstacles[{i}].points", f"the world would have more than {MAX_OBSTACLES:,} obstacles "
                                                                   "(each segment of a polyline counts as one; rnql_envs.world_file.MAX_OBSTACLES)")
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
    return dict(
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

