"""Animations of navigation runs (``rnql-navigate --video PATH``): the robot driving the world, as a GIF.

The panels are :func:`~torchrl_rnql.experiments.navigation.plot_results`' (one per start: the world,
the start, the goal), and each frame adds the robot's body (its oriented 8 x 6 rectangle,
:class:`rnql_envs.robot.RobotBody`), its range beams (read again from the world at the drawn pose by
the environment's own :class:`rnql_envs.sensors.RangeSensor`, so each ends where the sensor hit) and
the trail so far. The runs play side by side, step for step; a run that has ended holds its last pose.
The steps are subsampled evenly to at most ``frames`` frames, so the file's size does not grow with
the run's length (docs/experiments.md, "Animations"). GIF only: matplotlib's ``PillowWriter`` needs
nothing but Pillow (a matplotlib dependency); an MP4 would need ffmpeg, which this package does not
install.
"""
from __future__ import annotations

import pathlib

import gymnasium as gym
import numpy as np
from matplotlib.animation import PillowWriter

from torchrl_rnql.experiments.checkpoints import OutputError, atomic_write_bytes, check_writable
from torchrl_rnql.experiments.navigation import NavigationResult, draw_panels, verdict

__all__ = ["VIDEO_SUFFIXES", "check_video_path", "frame_steps", "write_animation"]

VIDEO_SUFFIXES = (".gif",)
"""The animation formats written (by suffix)."""


def check_video_path(path) -> pathlib.Path:
    """Refuse (:class:`OutputError`, one line naming ``--video``) a path of another suffix than
    :data:`VIDEO_SUFFIXES`, a folder, or one whose folder cannot take files (created if missing and
    probed, as ``--out`` is: before the runs). An existing file is replaced, as ``rnql-navigate``'s
    figure is."""
    path = pathlib.Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise OutputError(f"--video {path}: the supported suffixes are {', '.join(VIDEO_SUFFIXES)} "
                          "(an MP4 needs ffmpeg, which torchrl-rnql does not install)")
    if path.is_dir():
        raise OutputError(f"--video {path} is a folder, not a file")
    try:
        check_writable(path.parent)
    except OutputError as err:
        raise OutputError(f"--video {path}: {str(err).removeprefix('--out ')}") from None
    return path


def frame_steps(lengths, frames: int) -> np.ndarray:
    """The step drawn by each frame: ``frames`` (or fewer, if the runs are shorter) evenly spaced
    steps from 0 to the longest run's last, both ends included; ``lengths`` are the runs' pose counts."""
    if not (isinstance(frames, int) and frames >= 2):
        raise ValueError(f"frames must be an int >= 2, got {frames!r}")
    return np.unique(np.linspace(0, max(lengths) - 1, frames).round().astype(int))


class _GifWriter(PillowWriter):
    """matplotlib's ``PillowWriter``, finishing into an open binary file (the atomic writer's
    temporary, whose name has no ``.gif``), every frame on one palette of ``colors`` colours, no
    dithering (so the still background stays still and compresses), the last frame held ``hold_ms``."""

    def __init__(self, fh, *, fps: float, colors: int, hold_ms: int) -> None:
        super().__init__(fps=fps)
        self._fh, self._colors, self._hold_ms = fh, colors, hold_ms

    def finish(self) -> None:
        from PIL import Image

        palette = self._frames[-1].quantize(self._colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        frames = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in self._frames]
        step_ms = int(round(1000 / self.fps))
        frames[0].save(self._fh, format="GIF", save_all=True, append_images=frames[1:], loop=0, optimize=True,
                       duration=[step_ms] * (len(frames) - 1) + [max(step_ms, self._hold_ms)])


def write_animation(results: list[NavigationResult], path, *, frames: int = 80, fps: float = 12.0, dpi: int = 90,
                    panel: tuple[float, float] = (2.4, 3.2), colors: int = 48, beams: bool = True,
                    title: str = "") -> pathlib.Path:
    """Write an animated GIF of the runs to ``path`` atomically and return the path.

    ``frames`` caps the frames (>= 2; the steps are subsampled evenly, :func:`frame_steps`), shown
    at ``fps`` with the last held 1.5 s; ``dpi``, ``panel`` (inches per panel) and ``colors`` (the
    palette) set the size of the file; ``beams`` draws the range beams.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    if not results:
        raise ValueError("write_animation needs at least one navigation result")
    path = check_video_path(path)
    steps = frame_steps([len(r.trajectory) for r in results], frames)
    fig, axes = draw_panels(results, panel=panel, trajectories=False)
    if title:
        fig.suptitle(title, fontsize="medium")
    panels = []
    for ax, res in zip(axes, results):
        ax.set_axis_off()  # the world's border is drawn; ticks would cost most of each frame's drawing
        env = gym.make("RNQL/Navigation-v0", world=res.world).unwrapped  # its body, sensor and space
        trail, = ax.plot([], [], "-", color="tab:blue", lw=1.0)
        body = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, facecolor="tab:blue", edgecolor="black", lw=0.5))
        rays = ax.add_collection(LineCollection([], colors="tab:orange", linewidths=0.8)) if beams else None
        panels.append((ax, res, env, trail, body, rays))
    fig.tight_layout(pad=0.4, rect=(0, 0, 1, 0.93 if title else 1))  # after the axes went off: no tick labels

    def draw(fh) -> None:
        writer = _GifWriter(fh, fps=fps, colors=colors, hold_ms=1500)
        with writer.saving(fig, path, dpi):
            for step in steps:
                for ax, res, env, trail, body, rays in panels:
                    k = min(int(step), len(res.trajectory) - 1)
                    x, y, theta = (float(v) for v in res.trajectory[k])
                    trail.set_data(res.trajectory[:k + 1, 0], res.trajectory[:k + 1, 1])
                    body.set_xy(env.body.corners(x, y, theta))
                    if rays is not None:
                        rays.set_segments(env.sensor.ray_segments(x, y, theta, env.sensor.read(env.space, x, y, theta)))
                    ended = k == len(res.trajectory) - 1
                    ax.set_title(f"{res.start}: {verdict(res)}, {res.steps} steps" if ended else
                                 f"{res.start}: step {k}", fontsize="small", y=1.0)
                writer.grab_frame()

    try:
        atomic_write_bytes(path, draw)
    finally:
        plt.close(fig)
        for _, _, env, *_ in panels:
            env.close()
    return path
