"""Navigation runs on the generated worlds (:mod:`torchrl_rnql.bench.worlds`) and their metrics.

One run is one controller from one planner-proven ``start -> goal`` pair of one world, on
``RNQL/Navigation-v0`` with the task's default sensors and actions. Its record (docs/unknown_worlds.md)
holds:

* ``ending``: ``reached``, ``collision``, ``stall`` (the stop rule of the avoidance checks,
  :class:`~torchrl_rnql.experiments.behaviours.StallDetector`, applies to navigation too: a stall on
  the spot, or an orbit in a small loop, which the record's ``orbit`` marks) or ``timeout`` (``max_steps``);
* ``spl``: success weighted by path length (Anderson et al. 2018), ``S l / max(p, l)`` with ``p`` the
  robot's path length and ``l`` the planner's shortest path less the goal radius (the run ends on
  entering the goal's disc);
* ``min_clearance``: the least distance from the robot's centre to an obstacle or wall over the run
  (exact, from the world's primitives; the body's half-width is 3, its circumradius 5);
* ``steps`` and ``avoidance_share``: the share of steps at which eq. 9 hands control to the
  avoidance module (for a reactive controller: at which eq. 9's predicate holds);
* a compact trajectory (every :data:`TRAJECTORY_STRIDE`-th pose, 0.1-unit precision) kept in a file
  of its own, so that any run can be drawn again.

Controllers: ``learned`` (an avoidance and a goal-seeking module switched by eq. 9,
:class:`~torchrl_rnql.switch.BehaviourSwitch`) and any callable factory ``env -> policy`` (the
reactive controllers).
"""
from __future__ import annotations

import time
from typing import Callable

import gymnasium as gym
import numpy as np

from torchrl_rnql.evaluation import greedy_rollout
from torchrl_rnql.switch import use_avoidance

__all__ = ["ENDINGS", "TRAJECTORY_STRIDE", "learned_controller", "no_module_record", "run_pair", "run_worlds", "summarise"]

ENDINGS = ("reached", "collision", "stall", "timeout")
TRAJECTORY_STRIDE = 5
NAV_MAX_STEPS = 2000


def learned_controller(avoidance, goal_seeking, safe_distance: float | None = None) -> Callable:
    """``env -> policy``: the two modules switched by eq. 9 on ``env``'s sensors (the greedy numpy path), at
    the safe distance ``safe_distance`` (None: the env's, the paper's 15); the policy's ``safe_distance``
    attribute says which."""
    from torchrl.data import Categorical

    from torchrl_rnql.switch import BehaviourSwitch

    def make(env):
        d_s = env.safe_distance if safe_distance is None else safe_distance
        switch = BehaviourSwitch(avoidance, goal_seeking, Categorical(env.action_space.n), num_ranges=len(env.sensor),
                                 sensor_range=env.sensor_range, safe_distance=d_s)
        policy = switch.numpy_policy()
        policy.safe_distance = d_s
        return policy

    return make


def _compact(poses: np.ndarray) -> list:
    keep = poses[::TRAJECTORY_STRIDE]
    if len(poses) and (len(poses) - 1) % TRAJECTORY_STRIDE:
        keep = np.concatenate([keep, poses[-1:]])
    return np.round(keep[:, :2], 1).tolist()


def run_pair(env, bench_world, pair, make_policy: Callable, *, max_steps: int = NAV_MAX_STEPS) -> tuple:
    """One run of ``make_policy(env)`` from ``pair`` of ``bench_world`` on ``env`` (a Navigation env of that
    world, unwrapped); ``(record, compact trajectory)``."""
    from torchrl_rnql.experiments.behaviours import StallDetector

    grid = bench_world.clearance
    policy = make_policy(env)
    if hasattr(policy, "reset"):
        policy.reset()
    n, d_max, d_s = len(env.sensor), env.sensor_range, getattr(policy, "safe_distance", env.safe_distance)
    avoided = [0]

    def counted(obs):
        avoided[0] += bool(use_avoidance(float(np.min(obs[:n])) * d_max, d_s))
        return policy(obs)

    detector = StallDetector()
    t0 = time.perf_counter()
    r = greedy_rollout(env, counted, max_steps=max_steps, options={"start": pair.start}, record="pose",
                       until=detector)
    wall = time.perf_counter() - t0
    poses = r.trajectory
    path = float(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum())
    clear = min(grid.at(x, y) for x, y in poses[:, :2])
    ending = {"cap": "timeout"}.get(r.outcome, r.outcome)
    shortest = max(pair.shortest - env.goal_radius, 0.0)
    reached = ending == "reached"
    spl = (shortest / max(path, shortest) if max(path, shortest) > 0 else 1.0) if reached else 0.0
    rec = dict(world=bench_world.name, level=bench_world.level, start=pair.start, ending=ending, steps=r.steps,
               path_length=round(path, 2), shortest=round(pair.shortest, 2), spl=round(spl, 4),
               min_clearance=round(clear, 2), avoidance_share=round(avoided[0] / max(r.steps, 1), 3),
               eval_wall_s=round(wall, 3))
    if ending == "stall":
        rec["orbit"] = detector.ending == "orbit"
    return rec, _compact(poses)


def run_worlds(worlds, make_policy: Callable, *, max_steps: int = NAV_MAX_STEPS, on_run=None, skip=()) -> list:
    """:func:`run_pair` for every pair of every world of ``worlds`` (BenchWorlds) but the ``(world name,
    start)`` in ``skip``; ``on_run(record, trajectory)`` sees each run as it ends. The records, in order."""
    out = []
    for bw in worlds:
        pairs = [p for p in bw.pairs if (bw.name, p.start) not in skip]
        if not pairs:
            continue
        env = gym.make("RNQL/Navigation-v0", world=bw.world, start=pairs[0].start, goal=pairs[0].goal).unwrapped
        for pair in pairs:
            rec, traj = run_pair(env, bw, pair, make_policy, max_steps=max_steps)
            out.append(rec)
            if on_run is not None:
                on_run(rec, traj)
        env.close()
    return out


def no_module_record(bench_world, pair) -> dict:
    """The record of a run that could not happen: its controller's training left no module (a failure)."""
    return dict(world=bench_world.name, level=bench_world.level, start=pair.start, ending="no_module",
                steps=0, path_length=0.0, shortest=round(pair.shortest, 3), spl=0.0, min_clearance=None,
                avoidance_share=0.0, eval_wall_s=0.0)


def summarise(records) -> dict:
    """``{(algo, level): row}`` over the records: runs, the share of each ending (%), mean SPL, the mean
    minimum clearance, and the number of training seeds."""
    groups: dict = {}
    for r in records:
        groups.setdefault((r.get("algo"), r["level"]), []).append(r)
    out = {}
    for key, runs in sorted(groups.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        n = len(runs)
        row = dict(runs=n, seeds=len({r.get("seed") for r in runs}))
        for e in ENDINGS:
            row[e] = 100.0 * sum(r["ending"] == e for r in runs) / n
        row["spl"] = sum(r["spl"] for r in runs) / n
        clear = [r["min_clearance"] for r in runs if r["min_clearance"] is not None]
        row["no_module"] = 100.0 * sum(r["ending"] == "no_module" for r in runs) / n
        row["min_clearance"] = float(np.median(clear)) if clear else None
        row["steps"] = float(np.median([r["steps"] for r in runs]))
        row["avoidance_share"] = sum(r["avoidance_share"] for r in runs) / n
        out[key] = row
    return out

