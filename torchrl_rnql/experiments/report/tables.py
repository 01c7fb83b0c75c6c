"""The markdown tables of the results page, from trial records (the paper's Tables 2-5, navigation).

Also the few statistics the tables and :mod:`~torchrl_rnql.experiments.report.verdicts` share.
"""
from __future__ import annotations

import math

import numpy as np

from torchrl_rnql.experiments.protocol import ALGORITHMS, AVOIDANCE_TEST_WORLDS, GOAL_TEST_STARTS, NAV_ALGOS, \
    NAV_CASES, NAV_STARTS

__all__ = ["censored_mean", "fmt", "goal_steps_table", "mean_converged", "moving_time_table",
           "navigation_start_table", "navigation_table", "rate", "summary", "training_table"]


def fmt(x, digits=0) -> str:
    """``x`` with thousands separators and ``digits`` decimals; a dash for None or NaN."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:,.{digits}f}"


def summary(values):
    """:func:`torchrl_rnql.evaluation.summarize_trials` (imported here, so that this module loads no torch)."""
    from torchrl_rnql.evaluation import summarize_trials

    return summarize_trials(values)


def censored_mean(results: list[dict], kind: str, algo: str) -> float:
    """Mean learning steps over every trial that started, a non-converged one at the steps it ran."""
    vals = [r["train_steps"] for r in results if r["kind"] == kind and r["algo"] == algo and r.get("failure", "") != "init"
            and r.get("failure", "") != "numerical"]
    return float(np.mean(vals)) if vals else math.nan


def mean_converged(results: list[dict], kind: str, algo: str, field: str) -> float:
    """Mean of ``field`` over the converged trials (NaN if none converged)."""
    vals = [r[field] for r in results if r["kind"] == kind and r["algo"] == algo and r["converged"]]
    return float(np.mean(vals)) if vals else math.nan


def rate(results: list[dict], kind: str, algo: str) -> float:
    """The share of trials that converged."""
    rows = [r for r in results if r["kind"] == kind and r["algo"] == algo]
    return sum(r["converged"] for r in rows) / max(len(rows), 1)


def training_table(results: list[dict], kind: str, algos: list[str]) -> str:
    """Training steps and time: mean, STD, and the trial closest to the mean (paper Tables 2-4).

    The means are over the converged trials, as the paper's are; the last column counts every trial,
    a non-converged one at the steps it ran (the cap), so that an algorithm which converges rarely
    cannot look fast by its few quick successes.
    """
    lines = ["| algorithm | converged | training steps: mean ± STD | closest trial (seed: steps) "
             "| training time (s): mean ± STD | closest trial (seed: s) | steps, every trial (non-converged at the cap) |",
             "|---|---|---|---|---|---|---|"]
    for algo in algos:
        rows = [r for r in results if r["kind"] == kind and r["algo"] == algo]
        if not rows:
            continue
        steps = summary([r["train_steps"] if r["converged"] else math.nan for r in rows])
        times = summary([r["train_time_s"] if r["converged"] else math.nan for r in rows])
        conv = sum(r["converged"] for r in rows)
        failed = sum(r.get("failure") == "init" for r in rows)
        broke = sum(r.get("failure") == "numerical" for r in rows)
        notes = ([f"{failed} could not initialise"] if failed else []) + ([f"{broke} lost P's positive definiteness"] if broke else [])
        conv_text = f"{conv}/{len(rows)}" + (f" ({'; '.join(notes)})" if notes else "")
        closest_s = f"{rows[steps.closest_index]['seed']}: {fmt(steps.closest_value)}" if steps.n else "–"
        closest_t = f"{rows[times.closest_index]['seed']}: {fmt(times.closest_value, 2)}" if times.n else "–"
        lines.append(f"| {ALGORITHMS[algo][1]} | {conv_text} | {fmt(steps.mean)} ± {fmt(steps.std)} | "
                     f"{closest_s} | {fmt(times.mean, 2)} ± {fmt(times.std, 2)} | {closest_t} | "
                     f"{fmt(censored_mean(results, kind, algo))} |")
    return "\n".join(lines)


def moving_time_table(results: list[dict], algos: list[str], cap: int) -> str:
    """Collision-free moving time of the trained avoidance policies, per world (cap = the paper's 50,000)."""
    head = "| algorithm | " + " | ".join(
        f"{w}: mean moving time / runs at cap / runs ending in collision" for w in AVOIDANCE_TEST_WORLDS) + " |"
    lines = [head, "|---|" + "---|" * len(AVOIDANCE_TEST_WORLDS)]
    for algo in algos:
        rows = [r for r in results if r["kind"] == "avoidance" and r["algo"] == algo]
        if not rows:
            continue
        cells = []
        for world in AVOIDANCE_TEST_WORLDS:
            runs = [t for r in rows for k, t in r["tests"].items() if k.startswith(world + "/")]
            if not runs:
                cells.append("–")
                continue
            mean = float(np.mean([t["steps"] for t in runs]))
            at_cap = sum(t["steps"] >= cap for t in runs)
            coll = sum(t["collision"] for t in runs)
            cells.append(f"{fmt(mean)} / {at_cap} of {len(runs)} / {coll}")
        lines.append(f"| {ALGORITHMS[algo][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def goal_steps_table(results: list[dict], algos: list[str]) -> str:
    """Moving steps to the goal from the verification starts (paper Table 5): mean over reaching trials."""
    starts = ["train", *GOAL_TEST_STARTS]
    lines = ["| algorithm | " + " | ".join(f"{s}: steps (reached)" for s in starts) + " |",
             "|---|" + "---|" * len(starts)]
    for algo in algos:
        rows = [r for r in results if r["kind"] == "goal_seeking" and r["algo"] == algo]
        if not rows:
            continue
        cells = []
        for s in starts:
            reached = [r["tests"][s]["steps"] for r in rows if r["tests"][s]["reached"]]
            cells.append(f"{fmt(float(np.mean(reached))) if reached else '–'} ({len(reached)}/{len(rows)})")
        lines.append(f"| {ALGORITHMS[algo][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def navigation_table(rows: list[dict]) -> str:
    """Combined navigation (eq. 9): per algorithm and world/goal case, goals reached and collisions."""
    cases = [(w, g) for w, g in NAV_CASES]
    lines = ["| algorithm | " + " | ".join(f"{w} ({g or 'goal'})" for w, g in cases) + " |",
             "|---|" + "---|" * len(cases)]
    for algo in NAV_ALGOS:
        sub = [r for r in rows if r["algo"] == algo]
        if not sub:
            continue
        cells = []
        for w, g in cases:
            case = [r for r in sub if r["world"] == w and r["goal"] == (g or "goal")]
            ok = sum(r["reached"] for r in case)
            coll = sum(r["collision"] for r in case)
            cells.append(f"{ok}/{len(case)} reached, {coll} collisions")
        lines.append(f"| {ALGORITHMS[algo][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def navigation_start_table(rows: list[dict], algo: str) -> str:
    """Combined navigation of one algorithm: goals reached per world/goal case and start."""
    lines = ["| world (goal) | " + " | ".join(NAV_STARTS) + " |", "|---|" + "---|" * len(NAV_STARTS)]
    for w, g in NAV_CASES:
        cells = []
        for s in NAV_STARTS:
            case = [r for r in rows if r["algo"] == algo and r["world"] == w and r["goal"] == (g or "goal") and r["start"] == s]
            cells.append(f"{sum(r['reached'] for r in case)}/{len(case)}")
        lines.append(f"| {w} ({g or 'goal'}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)
