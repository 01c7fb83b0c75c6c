"""The primitive obstacles of a world: convex polygons, discs and thick segments.

World files also offer rectangles and polylines; :mod:`rnql_envs.world_file` turns them into
polygons and segments, so a :class:`~rnql_envs.world.World` holds these three types only. Lengths
are map units (cm).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Polygon", "Circle", "Segment", "Obstacle", "extent"]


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


def extent(ob: Obstacle) -> tuple[float, float, float, float]:
    """Bounding box (xmin, ymin, xmax, ymax) of an obstacle."""
    if isinstance(ob, Polygon):
        xs, ys = zip(*ob.vertices)
        return min(xs), min(ys), max(xs), max(ys)
    if isinstance(ob, Circle):
        (x, y), r = ob.center, ob.radius
        return x - r, y - r, x + r, y + r
    r = ob.radius
    return min(ob.a[0], ob.b[0]) - r, min(ob.a[1], ob.b[1]) - r, max(ob.a[0], ob.b[0]) + r, max(ob.a[1], ob.b[1]) + r
