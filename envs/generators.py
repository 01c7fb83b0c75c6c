"""Procedural worlds from a seed: random obstacle fields and random perfect mazes.

Both generators are deterministic in ``seed`` and return ordinary :class:`~rnql_envs.world.World` s
(also reachable as :meth:`World.random_obstacles` and :meth:`World.random_maze`); docs/worlds.md,
"Procedural worlds", describes them.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .obstacles import Circle, Obstacle, Polygon, Segment
from .robot import RobotBody
from .world import World

__all__ = ["random_obstacles", "random_maze"]


def random_obstacles(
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
    base = World(name=f"random_obstacles_{seed}", width=width, height=height, obstacles=tuple(obstacles),
                 source=f"<generated random_obstacles seed={seed}>")
    return _with_random_starts_and_goal(base, rng, num_starts, goal_clearance)


def random_maze(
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
    return World(
        name=f"random_maze_{seed}", width=width, height=height, obstacles=tuple(segments), starts=starts,
        goals={"goal": ((gc + 0.5) * cw, (gr + 0.5) * ch)}, default_goal="goal",
        source=f"<generated random_maze seed={seed}>",
    )


def _with_random_starts_and_goal(world: World, rng: np.random.Generator, num_starts: int, goal_clearance: tuple[float, float]) -> World:
    """``world`` with ``num_starts`` random clear starts and a goal whose clearance is in ``goal_clearance``."""
    space = world.build_space()
    body = RobotBody()
    starts: dict[str, tuple[float, float, float]] = {}
    margin = body.circumradius + 15.0
    for _ in range(10000):
        if len(starts) >= num_starts:
            break
        x, y = rng.uniform(0, world.width), rng.uniform(0, world.height)
        if world.clearance(x, y, space) >= margin:
            starts[f"start_{len(starts) + 1}"] = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
    lo, hi = goal_clearance
    best, best_score = None, -math.inf
    for _ in range(5000):
        x, y = rng.uniform(0, world.width), rng.uniform(0, world.height)
        d = world.clearance(x, y, space)
        score = -max(lo - d, d - hi, 0.0)
        if score > best_score:
            best, best_score = (float(x), float(y)), score
        if score == 0.0:
            break
    return World(
        name=world.name, width=world.width, height=world.height, walls=world.walls, obstacles=world.obstacles,
        starts=starts, goals={"goal": best}, default_goal="goal", source=world.source,
    )


def _check_generator_args(width: float, height: float, min_gap: float, size_range: Sequence[float]) -> None:
    for name, value in (("width", width), ("height", height)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    if not (isinstance(min_gap, (int, float)) and math.isfinite(min_gap) and min_gap >= 0):
        raise ValueError(f"min_gap must be a non-negative finite number, got {min_gap!r}")
    if len(size_range) != 2 or not (0 < size_range[0] <= size_range[1]):
        raise ValueError(f"size_range must be (min, max) with 0 < min <= max, got {size_range!r}")
