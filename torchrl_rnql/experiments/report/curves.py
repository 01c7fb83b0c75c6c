"""The learning curves of a run: the greedy check's steps against the training steps, per task and algorithm.

From the trial records' ``learning_curve`` (``[[training step, greedy check steps], ...]``, one pair
per stop-rule check); no module is loaded.
"""
from __future__ import annotations

import numpy as np

from torchrl_rnql.experiments.report.tables import algos_in, label

__all__ = ["curve_grid", "draw_learning_curves"]

_YLABEL = {"avoidance": "greedy check: steps without collision or stall",
           "goal_seeking": "greedy check: steps (to the goal, or the cap)"}


def curve_grid(curves: list) -> tuple[np.ndarray, np.ndarray]:
    """Learning curves ``[[step, value], ...]`` on the union of their steps, each carried forward from
    its last check (a trial that stopped at convergence keeps its last value): ``(steps, values)``
    with ``values[trial, step]``, NaN before a trial's first check."""
    steps = np.array(sorted({float(s) for c in curves for s, _ in c}))
    values = np.full((len(curves), len(steps)), np.nan)
    for i, c in enumerate(curves):
        c = sorted((float(s), float(v)) for s, v in c)
        if not c:
            continue
        xs, ys = np.array([s for s, _ in c]), np.array([v for _, v in c])
        idx = np.searchsorted(xs, steps, side="right") - 1
        values[i] = np.where(idx >= 0, ys[np.clip(idx, 0, None)], np.nan)
    return steps, values


def draw_learning_curves(results: list[dict], path, save) -> None:
    """One panel per task, one line per algorithm: the median over the trials and the interquartile
    band; written by ``save(fig, path, dpi)``."""
    import matplotlib.pyplot as plt

    kinds = [k for k in ("avoidance", "goal_seeking") if any(r["kind"] == k and r.get("learning_curve")
                                                              for r in results)]
    fig, axes = plt.subplots(1, len(kinds), figsize=(6.0 * len(kinds), 4.2), squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        for i, algo in enumerate(algos_in(results, kind)):
            curves = [r["learning_curve"] for r in results if r["kind"] == kind and r["algo"] == algo
                      and r.get("learning_curve")]
            if not curves:
                continue
            steps, values = curve_grid(curves)
            with np.errstate(all="ignore"):
                seen = ~np.all(np.isnan(values), axis=0)
                lo, mid, hi = (np.nanpercentile(values[:, seen], q, axis=0) for q in (25, 50, 75))
            color = f"C{i}"
            # a value holds from its check to the next: steps, not lines between checks
            ax.plot(steps[seen], mid, color=color, lw=1.5, drawstyle="steps-post",
                    label=f"{label(algo)} ({len(curves)} trials)")
            ax.fill_between(steps[seen], lo, hi, color=color, alpha=0.2, lw=0, step="post")
        ax.set_title(f"{kind}: median and interquartile band")
        ax.set_xlabel("training (learning) steps")
        ax.set_ylabel(_YLABEL[kind])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Learning curves (not in the paper)", fontsize=10)
    fig.tight_layout()
    save(fig, path, 90)
    plt.close(fig)
