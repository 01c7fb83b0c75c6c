"""A map-aware grid planner: exact clearance on a grid, the inflated free space, shortest paths.

The benchmark of generated worlds (docs/unknown_worlds.md) uses it twice: to prove each
start/goal pair reachable for the robot's body, and as the shortest path length of SPL (success
weighted by path length, Anderson et al. 2018). It knows the whole map, which the robot does not: it
is the upper bound on path length, not a controller.

* :func:`clearance_grid`: the distance from each cell centre to the nearest obstacle or wall, computed
  exactly from the world's primitives (negative inside an obstacle).
* :func:`shortest_path`: Dijkstra (``scipy.sparse.csgraph``) on the 8-connected grid of cells whose
  clearance is at least ``inflation`` (a diagonal move needs both of its side cells free), then the
  path pulled taut by line of sight over the same free cells. ``None`` when the goal is unreachable.

``scipy`` comes with the ``bench`` and ``test`` extras; only this module needs it.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .obstacles import Circle, Polygon, Segment
from .robot import RobotBody
from .world import World

__all__ = ["DEFAULT_INFLATION", "ClearanceGrid", "PlannedPath", "clearance_grid", "shortest_path"]

DEFAULT_INFLATION = RobotBody().circumradius + 2.0
"""The clearance a cell needs to be free: the robot's circumradius (5 map units) and a 2-unit margin."""


@dataclasses.dataclass(frozen=True)
class ClearanceGrid:
    """Clearance (map units) at the centres of ``resolution``-sized cells: ``values[j, i]`` at
    ``x = (i + 0.5) resolution``, ``y = (j + 0.5) resolution``."""

    values: np.ndarray
    resolution: float

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """The ``(row, column)`` of the cell holding ``(x, y)``, clipped to the grid."""
        ny, nx = self.values.shape
        return (min(max(int(y / self.resolution), 0), ny - 1), min(max(int(x / self.resolution), 0), nx - 1))

    def at(self, x: float, y: float) -> float:
        return float(self.values[self.cell(x, y)])


@dataclasses.dataclass(frozen=True)
class PlannedPath:
    """A shortest path: ``points (k, 2)`` from the start to the goal, pulled taut, and its ``length``."""

    points: np.ndarray
    length: float
    grid_length: float
    """the length of the 8-connected grid path before it was pulled taut"""


def _segment_distance(X, Y, a, b):
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    den = dx * dx + dy * dy
    t = np.clip(((X - ax) * dx + (Y - ay) * dy) / den, 0.0, 1.0) if den > 0 else 0.0
    return np.hypot(X - (ax + t * dx), Y - (ay + t * dy))


def _obstacle_distance(ob, X, Y):
    if isinstance(ob, Circle):
        return np.hypot(X - ob.center[0], Y - ob.center[1]) - ob.radius
    if isinstance(ob, Segment):
        return _segment_distance(X, Y, ob.a, ob.b) - ob.radius
    if isinstance(ob, Polygon):
        v = ob.vertices
        edges = list(zip(v, v[1:] + v[:1]))
        dist = np.min([_segment_distance(X, Y, a, b) for a, b in edges], axis=0)
        # inside a convex polygon: on the same side of every edge (either orientation)
        sides = np.stack([(b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0]) for a, b in edges])
        inside = (sides >= 0).all(0) | (sides <= 0).all(0)
        return np.where(inside, -dist, dist)
    raise TypeError(f"unknown obstacle type {type(ob).__name__}")  # pragma: no cover - World validates


def clearance_grid(world: World, resolution: float = 1.0) -> ClearanceGrid:
    """The clearance of every cell centre of ``world`` (:class:`ClearanceGrid`), from its primitives."""
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be a positive finite number, got {resolution!r}")
    nx, ny = max(1, int(math.ceil(world.width / resolution))), max(1, int(math.ceil(world.height / resolution)))
    if nx * ny > 4_000_000:
        raise ValueError(f"a {nx} x {ny} grid is too large: raise resolution (now {resolution})")
    X, Y = np.meshgrid((np.arange(nx) + 0.5) * resolution, (np.arange(ny) + 0.5) * resolution)
    d = np.full(X.shape, np.inf)
    if world.walls:
        d = np.minimum.reduce([X, world.width - X, Y, world.height - Y])
    for ob in world.obstacles:
        d = np.minimum(d, _obstacle_distance(ob, X, Y))
    return ClearanceGrid(values=d, resolution=float(resolution))


def _line_free(free: np.ndarray, grid: ClearanceGrid, p, q) -> bool:
    """Whether every sample (every half cell) of the segment ``p -> q`` lies in a free cell."""
    n = max(2, int(math.ceil(math.hypot(q[0] - p[0], q[1] - p[1]) / (0.5 * grid.resolution))) + 1)
    t = np.linspace(0.0, 1.0, n)
    xs, ys = p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])
    ny, nx = free.shape
    rows = np.clip((ys / grid.resolution).astype(int), 0, ny - 1)
    cols = np.clip((xs / grid.resolution).astype(int), 0, nx - 1)
    return bool(free[rows, cols].all())


def shortest_path(world: World, start, goal, *, inflation: float = DEFAULT_INFLATION, resolution: float = 1.0,
                  grid: ClearanceGrid | None = None) -> PlannedPath | None:
    """The shortest path for the robot's inflated body from ``start (x, y)`` to ``goal (x, y)``, or None.

    Free cells have clearance at least ``inflation``; the start and the goal must lie in free cells
    (else None). ``grid`` reuses a :func:`clearance_grid` of the same ``world`` and ``resolution``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    for name, p in (("start", start), ("goal", goal)):
        if len(p) < 2 or not all(math.isfinite(float(c)) for c in p[:2]):
            raise ValueError(f"{name} must be a finite point (x, y), got {p!r}")
    if not (math.isfinite(inflation) and inflation >= 0):
        raise ValueError(f"inflation must be a finite number >= 0, got {inflation!r}")
    grid = clearance_grid(world, resolution) if grid is None else grid
    free = grid.values >= inflation
    s, g = grid.cell(*start[:2]), grid.cell(*goal[:2])
    if not (free[s] and free[g]):
        return None
    ny, nx = free.shape
    index = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, costs = [], [], []
    r = grid.resolution
    for dj, di, cost in ((0, 1, r), (1, 0, r), (1, 1, r * math.sqrt(2)), (1, -1, r * math.sqrt(2))):
        j0, j1 = 0, ny - dj
        i0, i1 = max(0, -di), nx - max(0, di)
        a = free[j0:j1, i0:i1] & free[j0 + dj:j1 + dj, i0 + di:i1 + di]
        if dj and di:  # no corner cutting: both side cells free too
            a &= free[j0 + dj:j1 + dj, i0:i1] & free[j0:j1, i0 + di:i1 + di]
        src = index[j0:j1, i0:i1][a]
        dst = index[j0 + dj:j1 + dj, i0 + di:i1 + di][a]
        rows += [src, dst]
        cols += [dst, src]
        costs += [np.full(src.size, cost)] * 2
    n = ny * nx
    graph = coo_matrix((np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    dist, pred = dijkstra(graph, indices=index[s], return_predecessors=True)
    if not math.isfinite(dist[index[g]]):
        return None
    cells = [index[g]]
    while cells[-1] != index[s]:
        cells.append(pred[cells[-1]])
    cells.reverse()
    js, is_ = np.divmod(np.asarray(cells), nx)
    pts = np.stack([(is_ + 0.5) * r, (js + 0.5) * r], axis=1)
    pts[0], pts[-1] = start[:2], goal[:2]
    # pull taut: from each kept point, the farthest later point in line of sight
    taut, k = [pts[0]], 0
    while k < len(pts) - 1:
        lo, hi = k + 1, len(pts) - 1
        while lo < hi:  # the last visible point, by bisection (visibility along a grid path is near-monotone)
            mid = (lo + hi + 1) // 2
            if _line_free(free, grid, pts[k], pts[mid]):
                lo = mid
            else:
                hi = mid - 1
        k = lo
        taut.append(pts[k])
    taut = np.asarray(taut, dtype=float)
    length = float(np.hypot(*np.diff(taut, axis=0).T).sum())
    return PlannedPath(points=taut, length=length, grid_length=float(dist[index[g]]))
