"""The figures of the results page, in the manner of the paper's Figs. 5-17 (closest-to-mean trials).

Each figure is written atomically (a temporary file renamed over the old one).
"""
from __future__ import annotations

import math
import pathlib

from torchrl_rnql.experiments.protocol import ALGORITHMS, AVOIDANCE_TEST_WORLDS, GOAL_TEST_STARTS, NAV_ALGOS, \
    NAV_CASES, NAV_STARTS, Protocol, checkpoint_path
from torchrl_rnql.experiments.report.tables import summary

__all__ = ["make_figures"]


def _save(fig, path: pathlib.Path, dpi: int) -> None:
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    atomic_write_bytes(path, lambda f: fig.savefig(f, dpi=dpi, format="png"))


def make_figures(results: list[dict], nav_rows: list[dict], proto: Protocol, fig_dir, root) -> list[str]:
    """Draw the figures into ``fig_dir``; returns their file names.

    ``root`` is the run directory the records' checkpoints are relative to.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import rnql_envs
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.behaviours import AVOIDANCE, GOAL_SEEKING, make_check_env
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.navigation import navigate_lean

    plt.rcParams["axes.titlesize"] = 8

    fig_dir = pathlib.Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []

    def closest(kind, algo):
        rows = [r for r in results if r["kind"] == kind and r["algo"] == algo and r["checkpoint"]]
        vals = [r["train_steps"] if r["converged"] else math.nan for r in rows]
        s = summary(vals)
        return rows[s.closest_index] if s.n else rows[0]

    def module(kind, algo):
        net, _ = load_module(checkpoint_path(closest(kind, algo), root), task=kind)
        return net

    shown = min(proto.success_steps, 3000)
    # Figs. 5-7: avoidance trajectories in the three worlds
    algos = ["rnql-pa", "rnql", "bpql"]
    fig, axes = plt.subplots(len(algos), 3, figsize=(10, 4.2 * len(algos)), squeeze=False)
    for i, algo in enumerate(algos):
        policy = GreedyQPolicy(module("avoidance", algo))
        for j, world in enumerate(AVOIDANCE_TEST_WORLDS):
            env = make_check_env(AVOIDANCE, world, start="nav_1")
            r = AVOIDANCE.greedy(env, policy, proto.success_steps, record="pose")
            end = "collision" if r.info["collision"] else ("stalled" if r.terminated else "no collision")
            rnql_envs.plot_trajectory(world, r.trajectory[:shown], ax=axes[i, j],
                                      title=f"{ALGORITHMS[algo][1].split(' (')[0]}{' PA' if 'pa' in algo else ''}, "
                                            f"{world}: {r.steps:,} steps, {end}")
    fig.suptitle(f"Avoidance, greedy, trials closest to the mean (first {shown:,} steps drawn)")
    fig.tight_layout()
    path = fig_dir / "avoidance_trajectories.png"
    _save(fig, path, dpi=90)
    plt.close(fig)
    written.append(path.name)

    # Figs. 8-12: goal-seeking from the training start and the four verification starts
    algos = ["rnql-pa", "rnql", "bpql"]
    starts = ["train", *GOAL_TEST_STARTS]
    fig, axes = plt.subplots(len(algos), len(starts), figsize=(3.0 * len(starts), 3.9 * len(algos)), squeeze=False)
    world = rnql_envs.World.load("open")
    for i, algo in enumerate(algos):
        policy = GreedyQPolicy(module("goal_seeking", algo))
        for j, start in enumerate(starts):
            env = make_check_env(GOAL_SEEKING, "open", start=start)
            r = GOAL_SEEKING.greedy(env, policy, proto.goal_check_steps, record="pose")
            ok = GOAL_SEEKING.succeeded(r, None)
            rnql_envs.plot_trajectory(world, r.trajectory, goal=world.goal(), ax=axes[i, j],
                                      title=f"{algo} {start}: {r.steps} steps{'' if ok else ', failed'}")
    fig.suptitle("Goal seeking (open world), trials closest to the mean")
    fig.tight_layout()
    path = fig_dir / "goal_seeking_trajectories.png"
    _save(fig, path, dpi=90)
    plt.close(fig)
    written.append(path.name)

    # Figs. 13-17: combined navigation, one figure per algorithm, rows = world/goal cases
    for algo in NAV_ALGOS:
        avoid, goal = module("avoidance", algo), module("goal_seeking", algo)
        fig, axes = plt.subplots(len(NAV_CASES), len(NAV_STARTS), figsize=(3.0 * len(NAV_STARTS), 3.9 * len(NAV_CASES)),
                                 squeeze=False)
        for i, (w, g) in enumerate(NAV_CASES):
            wobj = rnql_envs.World.load(w)
            for j, start in enumerate(NAV_STARTS):
                r, ok = navigate_lean(avoid, goal, w, g, start, max_steps=proto.nav_steps, record="pose")
                verdict = "reached" if ok else ("collision" if r.info["collision"] else "not reached")
                rnql_envs.plot_trajectory(wobj, r.trajectory, goal=wobj.goal(g), ax=axes[i, j],
                                          title=f"{w} ({g or 'goal'}) {start}: {verdict}")
        fig.suptitle(f"Combined navigation, {ALGORITHMS[algo][1]} (closest-to-mean modules)")
        fig.tight_layout()
        path = fig_dir / f"navigation_{algo}.png"
        _save(fig, path, dpi=80)
        plt.close(fig)
        written.append(path.name)
    return written
