"""Pictures of worlds: ``rgb_array`` frames (numpy only), a pygame window, matplotlib figures.

- :class:`WorldRenderer` rasterises a world once into a background image and draws the robot, its
  rays, the goal and the path on a copy per frame. It needs numpy only, so ``rgb_array`` works
  without any optional dependency.
- :class:`HumanViewer` shows frames in a pygame window (``render_mode="human"``); pygame is the
  optional extra ``render`` (``pip install "torchrl-rnql[render]"``).
- :func:`plot_trajectory` draws a world, a trajectory, the start and the goal with matplotlib, in
  the style of the paper's figures (imported lazily: the environments do not need matplotlib).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence

import numpy as np
from gymnasium.error import DependencyNotInstalled

from .obstacles import Circle, Polygon, Segment
from .robot import RobotBody
from .sensors import RangeSensor
from .world import World

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

__all__ = ["WorldRenderer", "HumanViewer", "plot_trajectory", "plot_world", "trajectory_from_infos"]

_BACKGROUND = (255, 255, 255)
_OBSTACLE = (90, 90, 90)
_WALL = (40, 40, 40)
_ROBOT = (30, 90, 200)
_RAY = (240, 150, 30)
_GOAL = (220, 30, 30)
_PATH = (80, 160, 255)


class WorldRenderer:
    """Rasterises a world at ``scale`` pixels per map unit; +y points up in the image.

    Args:
        world: the world to draw.
        scale: pixels per map unit (default 2: a 270 x 350 arena gives a 700 x 540 frame).
    """

    def __init__(self, world: World, scale: int = 2) -> None:
        if not (isinstance(scale, int) and scale >= 1):
            raise ValueError(f"scale must be a positive int, got {scale!r}")
        self.world = world
        self.scale = scale
        self.width_px = int(math.ceil(world.width * scale))
        self.height_px = int(math.ceil(world.height * scale))
        self.background = np.empty((self.height_px, self.width_px, 3), dtype=np.uint8)
        self.background[:] = _BACKGROUND
        for ob in world.obstacles:
            self._fill(self.background, ob, _OBSTACLE)
        if world.walls:
            self.background[:scale] = _WALL
            self.background[-scale:] = _WALL
            self.background[:, :scale] = _WALL
            self.background[:, -scale:] = _WALL

    def _grid(self, xmin: float, ymin: float, xmax: float, ymax: float):
        """Pixel index ranges and world coordinates of pixel centres inside a bounding box."""
        s = self.scale
        c0, c1 = max(int(math.floor(xmin * s)), 0), min(int(math.ceil(xmax * s)), self.width_px)
        r0 = max(int(math.floor((self.world.height - ymax) * s)), 0)
        r1 = min(int(math.ceil((self.world.height - ymin) * s)), self.height_px)
        if c0 >= c1 or r0 >= r1:
            return None
        xs = (np.arange(c0, c1) + 0.5) / s
        ys = self.world.height - (np.arange(r0, r1) + 0.5) / s
        return (r0, r1, c0, c1), np.meshgrid(xs, ys)

    def _fill(self, image: np.ndarray, ob: Polygon | Circle | Segment, colour) -> None:
        if isinstance(ob, Polygon):
            self.fill_polygon(image, np.asarray(ob.vertices), colour)
        elif isinstance(ob, Circle):
            self.fill_disc(image, ob.center, ob.radius, colour)
        else:
            self.fill_capsule(image, ob.a, ob.b, max(ob.radius, 0.5 / self.scale), colour)

    def fill_polygon(self, image: np.ndarray, vertices: np.ndarray, colour) -> None:
        """Fill a convex counter-clockwise polygon."""
        grid = self._grid(*vertices.min(axis=0), *vertices.max(axis=0))
        if grid is None:
            return
        (r0, r1, c0, c1), (gx, gy) = grid
        inside = np.ones(gx.shape, dtype=bool)
        for (ax, ay), (bx, by) in zip(vertices, np.roll(vertices, -1, axis=0)):
            inside &= (bx - ax) * (gy - ay) - (by - ay) * (gx - ax) >= 0
        image[r0:r1, c0:c1][inside] = colour

    def fill_disc(self, image: np.ndarray, center: Sequence[float], radius: float, colour) -> None:
        cx, cy = center
        grid = self._grid(cx - radius, cy - radius, cx + radius, cy + radius)
        if grid is None:
            return
        (r0, r1, c0, c1), (gx, gy) = grid
        image[r0:r1, c0:c1][(gx - cx) ** 2 + (gy - cy) ** 2 <= radius * radius] = colour

    def fill_capsule(self, image: np.ndarray, a: Sequence[float], b: Sequence[float], radius: float, colour) -> None:
        """Fill every pixel within ``radius`` of the segment ``a-b`` (a thick line)."""
        (ax, ay), (bx, by) = a, b
        grid = self._grid(min(ax, bx) - radius, min(ay, by) - radius, max(ax, bx) + radius, max(ay, by) + radius)
        if grid is None:
            return
        (r0, r1, c0, c1), (gx, gy) = grid
        dx, dy = bx - ax, by - ay
        t = np.clip(((gx - ax) * dx + (gy - ay) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
        image[r0:r1, c0:c1][(gx - ax - t * dx) ** 2 + (gy - ay - t * dy) ** 2 <= radius * radius] = colour

    def frame(
        self,
        *,
        pose: Sequence[float],
        body: RobotBody,
        sensor: RangeSensor | None = None,
        ranges: Sequence[float] | None = None,
        goal: Sequence[float] | None = None,
        goal_radius: float = 5.0,
        trajectory: Iterable[Sequence[float]] = (),
    ) -> np.ndarray:
        """A ``(height_px, width_px, 3)`` uint8 frame of the robot in the world."""
        image = self.background.copy()
        px = 0.6 / self.scale
        for point in trajectory:
            self.fill_disc(image, point[:2], max(px, 0.6), _PATH)
        if goal is not None:
            self.fill_disc(image, goal, goal_radius, _GOAL)
        x, y, theta = pose
        if sensor is not None:
            for start, end in sensor.ray_segments(x, y, theta, ranges):
                self.fill_capsule(image, start, end, max(px, 0.35), _RAY)
        self.fill_polygon(image, body.corners(x, y, theta), _ROBOT)
        return image


class HumanViewer:
    """A pygame window that shows frames at ``fps`` (``render_mode="human"``)."""

    def __init__(self, width: int, height: int, fps: float) -> None:
        try:
            import pygame
        except ImportError as exc:
            raise DependencyNotInstalled(
                'pygame is not installed; render_mode="human" needs it: run `pip install "torchrl-rnql[render]"`'
            ) from exc
        self._pygame = pygame
        pygame.display.init()
        self.screen = pygame.display.set_mode((width, height))
        pygame.display.set_caption("rnql_envs")
        self.clock = pygame.time.Clock()
        self.fps = fps

    def show(self, frame: np.ndarray) -> None:
        pygame = self._pygame
        pygame.event.pump()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self.screen.blit(surface, (0, 0))
        pygame.display.flip()
        self.clock.tick(self.fps)

    def close(self) -> None:
        self._pygame.display.quit()


def trajectory_from_infos(infos: Iterable[Mapping[str, Any]]) -> np.ndarray:
    """The ``(T, 3)`` array of poses ``[x, y, theta]`` from a sequence of step ``info`` dicts."""
    poses = [np.asarray(info["pose"], dtype=np.float64) for info in infos]
    return np.stack(poses) if poses else np.empty((0, 3))


def plot_trajectory(
    world: World | str,
    trajectory: Any = None,
    *,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    ax: Axes | None = None,
    title: str | None = None,
) -> Axes:
    """Draw a world, a trajectory, its start and its goal like the paper's figures.

    Args:
        world: a :class:`World` or a name/path for :meth:`World.load`.
        trajectory: robot positions as an ``(T, >=2)`` array-like of ``[x, y, ...]`` (a recorded
            rollout's poses), or a sequence of step ``info`` dicts (their ``"pose"`` is used), or
            None to draw the world alone.

    Keyword Args:
        start: the start pose ``(x, y[, theta])``, drawn as a triangle pointing along theta
            (default: the trajectory's first point, if any).
        goal: the goal ``(x, y)``, drawn as a red dot.
        ax: the Axes to draw into (default: a new figure).
        title: the Axes title.

    Returns:
        The matplotlib Axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Polygon as PolygonPatch
    from matplotlib.patches import Rectangle

    world = world if isinstance(world, World) else World.load(world)
    if ax is None:
        _, ax = plt.subplots(figsize=(4.0, 4.0 * world.height / world.width + 0.3))
    ax.add_patch(Rectangle((0, 0), world.width, world.height, fill=False, lw=2.0 if world.walls else 0.5,
                           edgecolor="black" if world.walls else "0.6"))
    for ob in world.obstacles:
        if isinstance(ob, Polygon):
            ax.add_patch(PolygonPatch(ob.vertices, closed=True, facecolor="0.45", edgecolor="black", lw=0.5))
        elif isinstance(ob, Circle):
            ax.add_patch(CirclePatch(ob.center, ob.radius, facecolor="0.45", edgecolor="black", lw=0.5))
        else:
            a, b = np.asarray(ob.a), np.asarray(ob.b)
            r = max(ob.radius, 0.5)
            n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a) * r
            # A thick segment is a rectangle with a round cap at each end.
            ax.add_patch(PolygonPatch([a + n, b + n, b - n, a - n], closed=True, facecolor="0.3", edgecolor="none"))
            for end in (a, b):
                ax.add_patch(CirclePatch(end, r, facecolor="0.3", edgecolor="none"))

    points = None
    if trajectory is not None:
        items = list(trajectory)
        if items and isinstance(items[0], Mapping):
            points = trajectory_from_infos(items)
        elif items:
            points = np.asarray(items, dtype=np.float64)
            if points.ndim != 2 or points.shape[1] < 2:
                raise ValueError(f"trajectory must have shape (T, 2) or (T, 3), got {points.shape}")
    if points is not None and len(points):
        ax.plot(points[:, 0], points[:, 1], ".", color="tab:blue", ms=1.5, label="trajectory")
        if start is None:
            start = points[0]
    if start is not None:
        sx, sy = start[0], start[1]
        theta = start[2] if len(start) > 2 else 0.0
        ax.plot([sx], [sy], marker=(3, 0, math.degrees(theta) - 90), color="tab:green", ms=9, ls="none", label="start")
    if goal is not None:
        ax.plot([goal[0]], [goal[1]], "o", color="red", ms=7, label="goal")
    ax.set_xlim(-5, world.width + 5)
    ax.set_ylim(-5, world.height + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (map units)")
    ax.set_ylabel("y (map units)")
    if title is not None:
        ax.set_title(title)
    return ax


def plot_world(world: World | str, *, ax: Axes | None = None, title: str | None = None) -> Axes:
    """Draw a world with every named start (green triangles) and goal (red dots), labelled."""
    world = world if isinstance(world, World) else World.load(world)
    ax = plot_trajectory(world, None, ax=ax, title=world.name if title is None else title)
    for key, (x, y, theta) in world.starts.items():
        ax.plot([x], [y], marker=(3, 0, math.degrees(theta) - 90), color="tab:green", ms=8, ls="none")
        ax.annotate(key, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=6, color="darkgreen")
    for key, (x, y) in world.goals.items():
        ax.plot([x], [y], "o", color="red", ms=6)
        ax.annotate(key, (x, y), textcoords="offset points", xytext=(4, -9), fontsize=6, color="darkred")
    return ax


def _main() -> None:
    """``python -m rnql_envs.rendering OUT_DIR [WORLD ...]``: write ``worlds_<name>.png`` figures."""
    import argparse
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .world_file import available_worlds

    parser = argparse.ArgumentParser(description=_main.__doc__)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("worlds", nargs="*", default=["open", "simple", "complex", "maze"])
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for name in args.worlds or available_worlds():
        ax = plot_world(name)
        path = args.out_dir / f"worlds_{Path(name).stem}.png"
        ax.figure.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(ax.figure)
        print(path)


if __name__ == "__main__":
    _main()
