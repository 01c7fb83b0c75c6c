"""Combined navigation: the avoidance and goal-seeking modules switched by eq. 9 (``rnql-navigate``).

Two paths make the same decisions: :func:`navigate` runs the TorchRL :class:`BehaviourSwitch` through a
``GymEnv`` (for a few runs and their figures), :func:`navigate_lean` the numpy switch (for tables of
many runs); ``tests/test_experiments.py`` checks that they agree. Both end a run that stalls or orbits
(the greedy runs' stall rule, :class:`~torchrl_rnql.experiments.behaviours.StallDetector`) as a failure.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Optional

import gymnasium as gym
import numpy as np
import torch
from torchrl.data import Categorical
from torchrl.envs import GymEnv
from torchrl.envs.gym_like import default_info_dict_reader

import rnql_envs
from torchrl_rnql.evaluation import greedy_rollout
from torchrl_rnql.experiments.checkpoints import atomic_write_bytes, load_module, shipped_checkpoint
from torchrl_rnql.switch import BehaviourSwitch

__all__ = ["NavigationResult", "draw_panels", "load_behaviours", "navigate", "navigate_lean", "plot_results",
           "results_table", "run_fields", "verdict"]


@dataclasses.dataclass
class NavigationResult:
    world: str
    goal: str
    start: str
    success: bool
    steps: int
    collision: bool
    min_clearance: float
    avoidance_share: float
    trajectory: np.ndarray
    stop: Optional[str] = None
    """``"stall"`` or ``"orbit"`` where the stall rule ended the run, else None"""


def load_behaviours(avoidance_path, goal_path):
    """The two trained modules, checked to be what their role needs: ``(avoidance, goal_seeking)``."""
    avoid, _ = load_module(avoidance_path, task="avoidance")
    goal, _ = load_module(goal_path, task="goal_seeking")
    return avoid, goal


def navigate(world: str, goal: str | None, starts, *, avoidance=None, goal_seeking=None, safe_distance: float = 15.0,
             max_steps: int = 2000) -> list[NavigationResult]:
    """Drive the switched policy (eq. 9) from each named start, on the TorchRL path; one result per start.

    ``avoidance`` and ``goal_seeking`` are checkpoint paths (default: the shipped RNQL modules).
    """
    avoid, goal_net = load_behaviours(avoidance or shipped_checkpoint("avoidance"),
                                      goal_seeking or shipped_checkpoint("goal_seeking"))
    results = []
    for start in starts:
        env = GymEnv("RNQL/Navigation-v0", world=world, goal=goal, start=start, safe_distance=safe_distance,
                     max_episode_steps=max_steps, categorical_action_encoding=True)
        env.set_info_dict_reader(default_info_dict_reader(["pose", "min_range", "collision", "goal_distance"]))
        base = env._env.unwrapped
        switch = BehaviourSwitch(avoid, goal_net, env.action_spec, num_ranges=len(base.sensor),
                                 sensor_range=base.sensor_range, safe_distance=safe_distance)
        env.set_seed(0)
        with torch.no_grad():
            td = env.rollout(max_steps, policy=switch, break_when_any_done=True)
        steps, stop = _stall_cut(td["next", "pose"].double().numpy(), bool(td["next", "terminated"][-1]))
        td = td[:steps]
        nxt = td["next"]
        poses = torch.cat([td["pose"][:1], nxt["pose"]]).numpy()
        collision = bool(nxt["collision"].any())
        reached = stop is None and bool(nxt["terminated"][-1].item()) and not collision
        results.append(NavigationResult(
            world=world, goal=goal or "default", start=start, success=reached, steps=steps,
            collision=collision, min_clearance=float(torch.cat([td["min_range"][:1], nxt["min_range"]]).min()),
            avoidance_share=float(td["behaviour"].float().mean()), trajectory=poses, stop=stop,
        ))
        env.close()
    return results


def _stall_cut(poses: np.ndarray, terminated_last: bool) -> tuple[int, Optional[str]]:
    """Where the stall rule ends a run whose poses after each step are ``poses`` (its last step
    terminal if ``terminated_last``): ``(steps, "stall" or "orbit")``, or ``(len(poses), None)``. The
    rule is asked after each step that did not reach a terminal state, as in :func:`greedy_rollout`."""
    from torchrl_rnql.experiments.behaviours import StallDetector

    detector, n = StallDetector(), len(poses)
    for t, pose in enumerate(poses, start=1):
        if not (t == n and terminated_last) and detector({"pose": pose}):
            return t, detector.ending
    return n, None


def navigate_lean(avoid, goal, world: str, goal_name, start, *, max_steps: int, record=None):
    """One switched greedy run on the lean numpy path (for tables of many runs); ``(rollout, reached)``.

    The same decisions as :func:`navigate` (``tests/test_experiments.py`` checks that the numpy switch
    matches the TorchRL one), without the per-step tensordicts; the run ends as a stall
    (``rollout.outcome == "stall"``, ``rollout.ending`` ``"stall"`` or ``"orbit"``) where the stall rule
    fires, and ``rollout.track`` is its compact trajectory (every 50 steps).
    """
    from torchrl_rnql.experiments.behaviours import StallDetector

    env = gym.make("RNQL/Navigation-v0", world=world, goal=goal_name, start=start).unwrapped
    switch = BehaviourSwitch(avoid, goal, Categorical(env.action_space.n), num_ranges=len(env.sensor),
                             sensor_range=env.sensor_range, safe_distance=env.safe_distance)
    rollout = greedy_rollout(env, switch.numpy_policy(), max_steps=max_steps, record=record, until=StallDetector())
    return rollout, rollout.outcome == "reached"


def run_fields(rollout) -> dict:
    """How a :func:`navigate_lean` run ended, as the records keep it: ``reached`` and
    :func:`~torchrl_rnql.experiments.greedy_tests.run_record`'s fields (its track a point every
    ``greedy_tests.SHORT_TRACK_EVERY`` steps)."""
    from torchrl_rnql.experiments.greedy_tests import SHORT_TRACK_EVERY, run_record

    return dict(reached=rollout.outcome == "reached", **run_record(rollout, SHORT_TRACK_EVERY))


def verdict(result: NavigationResult) -> str:
    """How a run ended, as the figures' titles say it: reached, collision, stall, orbit or not reached
    (the step cap)."""
    return "reached" if result.success else ("collision" if result.collision else (result.stop or "not reached"))


def draw_panels(results: list[NavigationResult], *, panel: tuple[float, float] = (3.2, 4.0), trajectories: bool = True):
    """A figure of one panel per start (at most 4 a row; ``panel`` inches each), in the style of the
    paper's Figs. 13-17: the world, the start, the goal and (with ``trajectories``) the path.
    Returns ``(figure, axes)``, one Axes per result; :func:`plot_results` and
    :mod:`torchrl_rnql.experiments.animation` draw on it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(panel[0] * cols, panel[1] * rows), squeeze=False)
    for ax, res in zip(axes.flat, results):
        world = rnql_envs.World.load(res.world)
        goal_xy = world.goal(None if res.goal == "default" else res.goal)
        rnql_envs.plot_trajectory(world, res.trajectory if trajectories else None, start=res.trajectory[0],
                                  goal=goal_xy, ax=ax, title=f"{res.start}: {verdict(res)}, {res.steps} steps")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    return fig, list(axes.flat)[:n]


def plot_results(results: list[NavigationResult], path, *, title: str = "") -> pathlib.Path:
    """One panel per start, in the style of the paper's Figs. 13-17."""
    import matplotlib.pyplot as plt

    fig, _ = draw_panels(results)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = pathlib.Path(path)
    atomic_write_bytes(path, lambda f: fig.savefig(f, dpi=110, format=path.suffix.lstrip(".") or "png"))
    plt.close(fig)
    return path


def results_table(results: list[NavigationResult]) -> str:
    lines = ["| world | goal | start | ended | steps | min clearance | avoidance steps |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.world} | {r.goal} | {r.start} | {verdict(r)} | {r.steps} | "
                     f"{r.min_clearance:.1f} | {100 * r.avoidance_share:.0f}% |")
    return "\n".join(lines)
