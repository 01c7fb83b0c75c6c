"""The figures of the results page: one counterpart of each of the paper's Figs. 5-17, and the learning curves.

:func:`plan_figures` says which figures a run's records call for (from the records alone, so that
the page does not depend on whether they were drawn); :func:`make_figures` draws them. The
trajectory figures load the trials' modules (the trial closest to the mean of each algorithm, as the
paper shows) and are drawn only where every module they need exists; the learning curves need the
records only. A figure is a deterministic function of the records and the modules, written
atomically, without metadata that changes between runs.
"""
from __future__ import annotations

import math
import pathlib
import textwrap

from torchrl_rnql.experiments.protocol import ALGORITHMS, GOAL_TEST_STARTS, NAV_CASES, NAV_STARTS, checkpoint_path
from torchrl_rnql.experiments.report.curves import draw_learning_curves
from torchrl_rnql.experiments.report.tables import algos_in, label, summary

__all__ = ["plan_figures", "make_figures"]

_MARKS = {"collision": dict(marker="X", color="red", ms=11, mec="black", mew=0.6),
          "stall": dict(marker="o", color="orange", ms=11, mfc="none", mew=2.0)}


def _families(nav_rows: list[dict]) -> tuple[list[str], list[str]]:
    """The algorithms with both modules (navigation rows): the RNQL ones and the others (the baselines)."""
    algos = algos_in(nav_rows)
    rnql = [a for a in algos if a in ALGORITHMS and ALGORITHMS[a][0].get("algo") == "rnql"]
    return rnql, [a for a in algos if a not in rnql]


def _short(algos: list[str]) -> str:
    return ", ".join(label(a) for a in algos)


def plan_figures(results: list[dict], nav_rows: list[dict]) -> list[dict]:
    """The figures the records call for, in page order: ``{"name", "caption", "panels", "modules"}``.

    ``panels`` are ``(row title, kind, algo, world, goal, start)``; ``modules`` the ``(kind, algo)``
    whose modules they need.
    """
    rnql, base = _families(nav_rows)
    goal_algos = algos_in(results, "goal_seeking")
    plan = []
    if any(r.get("learning_curve") for r in results):
        plan.append(dict(name="learning_curves.png", panels=[], modules=[],
                         caption="Learning curves (not in the paper): the greedy check's steps against the "
                                 "training steps, median and interquartile band over the trials"))

    def avoid(fig, name, what, algos, worlds):
        if algos:
            plan.append(dict(name=name, caption=f"Fig. {fig} (paper) — avoidance, {what}: {_short(algos)}",
                             panels=[(a, "avoidance", a, w, None, "nav_1") for a in algos for w in worlds],
                             modules=[("avoidance", a) for a in algos], cols=len(worlds)))

    avoid(5, "fig05_avoidance_rnql.png", "(a) the training world simple, (b) the testing world complex", rnql,
          ["simple", "complex"])
    avoid(6, "fig06_avoidance_baseline.png", "(a) the training world simple, (b) the testing world complex", base,
          ["simple", "complex"])
    if rnql or base:
        avoid(7, "fig07_avoidance_maze.png", "the maze, (a) RNQL and (b) the baseline", rnql + base, ["maze"])
    for fig, start in zip(range(8, 13), ["train", *GOAL_TEST_STARTS]):
        if goal_algos:
            plan.append(dict(name=f"fig{fig:02d}_goal_{start}.png", cols=len(goal_algos),
                             caption=f"Fig. {fig} (paper) — goal seeking from the start {start}: {_short(goal_algos)}",
                             panels=[(a, "goal_seeking", a, "open", None, start) for a in goal_algos],
                             modules=[("goal_seeking", a) for a in goal_algos]))
    for fig, (w, g) in zip(range(13, 17), NAV_CASES):
        if rnql:
            plan.append(dict(name=f"fig{fig}_navigation_{w}_{g or 'goal'}.png", cols=len(NAV_STARTS),
                             caption=f"Fig. {fig} (paper) — combined navigation in {w} ({g or 'goal'}) from each "
                                     f"start: {_short(rnql)}",
                             panels=[(a, "navigation", a, w, g, s) for a in rnql for s in NAV_STARTS],
                             modules=[(k, a) for a in rnql for k in ("avoidance", "goal_seeking")]))
    if base:
        first: dict = {}
        for w, g in NAV_CASES:  # each world's first case: the paper's Fig. 17 shows one goal per world
            first.setdefault(w, (w, g))
        cases = list(first.values())
        plan.append(dict(name="fig17_navigation_baseline.png", cols=2,  # a row per world
                         caption=f"Fig. 17 (paper) — combined navigation of the baseline in each world, "
                                 f"from two starts each: {_short(base)}",
                         panels=[(a, "navigation", a, w, g, s) for a in base for w, g in cases for s in NAV_STARTS[:2]],
                         modules=[(k, a) for a in base for k in ("avoidance", "goal_seeking")]))
    return plan


def _closest(results: list[dict], kind: str, algo: str):
    """The trial closest to the mean training steps of the converged ones (any trial with a module if none)."""
    rows = [r for r in results if r["kind"] == kind and r["algo"] == algo and r["checkpoint"]]
    if not rows:
        return None
    s = summary([r["train_steps"] if r["converged"] else math.nan for r in rows])
    return rows[s.closest_index] if s.n else rows[0]


def _save(fig, path: pathlib.Path, dpi: int) -> None:
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    atomic_write_bytes(path, lambda f: fig.savefig(f, dpi=dpi, format="png", metadata={"Software": None}))


def _outcome(r, kind: str, reached: bool | None = None) -> str:
    if hasattr(r, "outcome"):
        return r.outcome
    if r.info.get("collision"):
        return "collision"
    if reached:
        return "reached"
    return ("stall" if kind == "avoidance" else "reached") if r.terminated else "cap"


def _legend(fig) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker=(3, 0, 0), color="tab:green", ms=9, ls="none", label="start"),
               Line2D([], [], marker="o", color="red", ms=7, ls="none", label="goal"),
               Line2D([], [], marker=".", color="tab:blue", ms=6, ls="none", label="path"),
               Line2D([], [], ls="none", label="collision", **_MARKS["collision"]),
               Line2D([], [], ls="none", label="stall", **_MARKS["stall"])]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False, fontsize=9)


def make_figures(results: list[dict], nav_rows: list[dict], proto: dict, fig_dir, root, log=None) -> list[str]:
    """Draw the figures of :func:`plan_figures` into ``fig_dir``; returns the names drawn.

    ``proto`` is run.json's protocol; ``root`` the folder the records' checkpoints are relative to.
    A figure whose modules are not all there is not drawn (``log`` says which).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"axes.titlesize": 8})
    fig_dir = pathlib.Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    written, cache, nets = [], {}, {}

    def module(kind, algo):
        from torchrl_rnql.experiments.checkpoints import load_module

        if (kind, algo) not in nets:
            nets[kind, algo] = load_module(checkpoint_path(_closest(results, kind, algo), root), task=kind)[0]
        return nets[kind, algo]

    def has_module(kind, algo):
        rec = _closest(results, kind, algo)
        return rec is not None and checkpoint_path(rec, root).is_file()

    def rollout(kind, algo, world, goal, start):
        key = (kind, algo, world, goal, start)
        if key not in cache:
            from torchrl_rnql.evaluation import GreedyQPolicy
            from torchrl_rnql.experiments.behaviours import TASKS, make_check_env
            from torchrl_rnql.experiments.navigation import navigate_lean

            if kind == "navigation":
                r, ok = navigate_lean(module("avoidance", algo), module("goal_seeking", algo), world, goal, start,
                                      max_steps=proto["nav_steps"], record="pose")
                cache[key] = (r, _outcome(r, kind, ok))
            else:
                task = TASKS[kind]
                cap = proto["success_steps"] if kind == "avoidance" else proto["goal_check_steps"]
                r = task.greedy(make_check_env(task, world, start=start), GreedyQPolicy(module(kind, algo)), cap,
                                record="pose")
                cache[key] = (r, _outcome(r, kind, task.succeeded(r, None) if kind == "goal_seeking" else None))
        return cache[key]

    for spec in plan_figures(results, nav_rows):
        path = fig_dir / spec["name"]
        if not spec["panels"]:
            draw_learning_curves(results, path, _save)
            written.append(spec["name"])
            continue
        missing = [f"{k}/{a}" for k, a in spec["modules"] if not has_module(k, a)]
        if missing:
            if log is not None:
                log(f"not drawn: {spec['name']} (no module for {', '.join(missing)} under {root})")
            continue
        _draw_panels(plt, spec, rollout, proto, path)
        written.append(spec["name"])
    return written


def _draw_panels(plt, spec: dict, rollout, proto: dict, path: pathlib.Path) -> None:
    import rnql_envs

    shown = min(proto["success_steps"], 3000)  # the first steps of a long avoidance run are drawn
    cols = spec["cols"]
    rows = math.ceil(len(spec["panels"]) / cols)
    width = 3.6 * cols
    top = 0.25 + 0.2 * len(textwrap.wrap(spec["caption"], width=int(11 * width))) + 0.35  # caption, panel titles
    height = 3.5 * rows + 0.45 + top
    fig, axes = plt.subplots(rows, cols, figsize=(width, height), squeeze=False, layout=None)
    for ax in axes.flat[len(spec["panels"]):]:
        ax.set_visible(False)
    for ax, (title, kind, algo, world, goal, start) in zip(axes.flat, spec["panels"]):
        r, end = rollout(kind, algo, world, goal, start)
        wobj = rnql_envs.World.load(world)
        goal_xy = None if kind == "avoidance" else wobj.goal(goal) if kind == "navigation" else wobj.goal()
        traj = r.trajectory[: shown + 1]
        drawn = "" if len(r.trajectory) <= shown + 1 else f", first {shown:,} drawn"
        rnql_envs.plot_trajectory(wobj, traj, goal=goal_xy, ax=ax,
                                  title=f"{label(algo)}\n{world}{f' ({goal})' if goal else ''}, {start}: "
                                        f"{r.steps:,} steps, {end}{drawn}")
        if end in _MARKS and not drawn:
            ax.plot([traj[-1][0]], [traj[-1][1]], ls="none", **_MARKS[end])
        ax.set_xticks([])  # the maps are to scale; no ticks: a panel stays readable at page width
        ax.set_yticks([])
        ax.set_xlabel("")
        ax.set_ylabel("")
    caption = textwrap.wrap(spec["caption"], width=int(11 * width))
    fig.suptitle("\n".join(caption), fontsize=10, y=1 - 0.1 / height, va="top")
    _legend(fig)
    # fixed margins (inches): no tight_layout, which draws the figure once more
    fig.subplots_adjust(left=0.02, right=0.98, top=1 - top / height, bottom=0.45 / height, wspace=0.08,
                        hspace=0.9 / 3.5)
    _save(fig, path, dpi=80)
    plt.close(fig)

