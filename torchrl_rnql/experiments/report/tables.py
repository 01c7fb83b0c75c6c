"""The markdown tables of the results page, from trial records (the paper's Tables 2-5, navigation).

Also the few statistics the tables and :mod:`~torchrl_rnql.experiments.report.verdicts` share.
"""
from __future__ import annotations

import math

import numpy as np

from torchrl_rnql.experiments.protocol import ALGORITHMS, AVOIDANCE_TEST_WORLDS, GOAL_TEST_STARTS, NAV_CASES, \
    NAV_STARTS

__all__ = ["algos_in", "censored_mean", "ending", "started", "fmt", "goal_steps_table", "label", "mean_converged",
           "moving_time_table", "navigation_start_table", "navigation_table", "rate", "summary", "training_table"]

ENDINGS = {"avoidance": ("cap", "collision", "stall"), "goal_seeking": ("reached", "collision", "stall", "cap")}
"""How a greedy run can end, in the order the tables count them (``"cap"``: the step cap ran out)."""


def label(algo: str) -> str:
    """An algorithm's label (:data:`~torchrl_rnql.experiments.protocol.ALGORITHMS`), else its name."""
    return ALGORITHMS[algo][1] if algo in ALGORITHMS else algo


def algos_in(rows: list[dict], kind=None) -> list[str]:
    """The algorithms of ``rows`` (of task ``kind``, if given), in :data:`ALGORITHMS`'s order, others after."""
    found = {r["algo"] for r in rows if kind is None or r.get("kind") == kind}
    order = list(ALGORITHMS)
    return sorted(found, key=lambda a: (order.index(a) if a in order else len(order), a))


def ending(run: dict, cap: int, goal: bool) -> str:
    """How one greedy run ended: ``"reached"`` (goal-seeking and navigation), ``"collision"``,
    ``"stall"``, ``"cap"`` (ran ``cap`` steps), else ``"other"``. A missing key counts as False
    (records written before the key existed)."""
    if goal and run.get("reached", False):
        return "reached"
    if run.get("collision", False):
        return "collision"
    if run.get("stalled", False):
        return "stall"
    return "cap" if run["steps"] >= cap else "other"


def _counts(runs: list[dict], cap: int, goal: bool) -> str:
    """``"a / b / c of n"`` in the order of the ending columns, ``", d other"`` where some ended otherwise."""
    names = ENDINGS["goal_seeking" if goal else "avoidance"]
    ends = [ending(t, cap, goal) for t in runs]
    other = sum(e == "other" for e in ends)
    return " / ".join(str(sum(e == n for e in ends)) for n in names) + f" of {len(runs)}" + (
        f", {other} other" if other else "")


def _ending_head(goal: bool) -> str:
    return " / ".join(ENDINGS["goal_seeking" if goal else "avoidance"])



def fmt(x, digits=0) -> str:
    """``x`` with thousands separators and ``digits`` decimals; a dash for None or NaN."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:,.{digits}f}"


def summary(values):
    """:func:`torchrl_rnql.evaluation.summarize_trials` (imported here, so that this module loads no torch)."""
    from torchrl_rnql.evaluation import summarize_trials

    return summarize_trials(values)


def started(results: list[dict], kind: str, algo: str) -> list[dict]:
    """The trials of ``(kind, algo)`` that started (their start did not fail, see protocol._failure_kind)."""
    return [r for r in results if r["kind"] == kind and r["algo"] == algo and r.get("failure", "") not in ("init", "numerical")]


def censored_mean(results: list[dict], kind: str, algo: str, field: str = "train_steps") -> float:
    """Mean of ``field`` over every trial that started, a non-converged one at what it ran (to the cap)."""
    vals = [r[field] for r in started(results, kind, algo)]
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

    The means are over the converged trials, as the paper's are; the last two columns count every
    trial that started, a non-converged one at the steps and time it ran (to the cap), so that an
    algorithm which converges rarely cannot look fast by its few quick successes.
    """
    lines = ["| algorithm | converged | training steps: mean ± STD | closest trial (seed: steps) "
             "| training time (s): mean ± STD | closest trial (seed: s) | every trial, non-converged at the cap: "
             "steps | every trial, non-converged at the cap: time (s) |",
             "|---|---|---|---|---|---|---|---|"]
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
        lines.append(f"| {label(algo)} | {conv_text} | {fmt(steps.mean)} ± {fmt(steps.std)} | "
                     f"{closest_s} | {fmt(times.mean, 2)} ± {fmt(times.std, 2)} | {closest_t} | "
                     f"{fmt(censored_mean(results, kind, algo))} | "
                     f"{fmt(censored_mean(results, kind, algo, 'train_time_s'), 2)} |")
    return "\n".join(lines)


def moving_time_table(results: list[dict], algos: list[str], cap: int) -> str:
    """Collision-free moving time of the trained avoidance policies, per world (cap = the paper's 50,000),
    and how the runs ended."""
    head = "| algorithm | " + " | ".join(
        f"{w}: mean steps; {_ending_head(False)} of runs" for w in AVOIDANCE_TEST_WORLDS) + " |"
    lines = [head, "|---|" + "---|" * len(AVOIDANCE_TEST_WORLDS)]
    for algo in algos:
        rows = [r for r in results if r["kind"] == "avoidance" and r["algo"] == algo]
        if not rows:
            continue
        cells = []
        for world in AVOIDANCE_TEST_WORLDS:
            runs = [t for r in rows for k, t in sorted(r["tests"].items()) if k.startswith(world + "/")]
            if not runs:
                cells.append("–")
                continue
            cells.append(f"{fmt(float(np.mean([t['steps'] for t in runs])))}; {_counts(runs, cap, False)}")
        lines.append(f"| {label(algo)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def goal_steps_table(results: list[dict], algos: list[str], cap: int) -> str:
    """Moving steps to the goal from the verification starts (paper Table 5): the mean over the
    trials that reached it, and how every trial's run ended (``cap``: the greedy run's cap)."""
    starts = ["train", *GOAL_TEST_STARTS]
    lines = ["| algorithm | " + " | ".join(f"{s}: mean steps (reached); {_ending_head(True)} of trials"
                                         for s in starts) + " |",
             "|---|" + "---|" * len(starts)]
    for algo in algos:
        rows = [r for r in results if r["kind"] == "goal_seeking" and r["algo"] == algo and r["tests"]]
        if not rows:
            continue
        cells = []
        for s in starts:
            runs = [r["tests"][s] for r in rows]
            reached = [t["steps"] for t in runs if t.get("reached", False)]
            cells.append(f"{fmt(float(np.mean(reached))) if reached else '–'}; {_counts(runs, cap, True)}")
        lines.append(f"| {label(algo)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def navigation_table(rows: list[dict], cap: int) -> str:
    """Combined navigation (eq. 9): per algorithm and world/goal case, how the runs ended."""
    cases = [(w, g) for w, g in NAV_CASES]
    lines = ["| algorithm | " + " | ".join(f"{w} ({g or 'goal'}): {_ending_head(True)} of runs" for w, g in cases) + " |",
             "|---|" + "---|" * len(cases)]
    for algo in algos_in(rows):
        sub = [r for r in rows if r["algo"] == algo]
        cells = [_counts([r for r in sub if r["world"] == w and r["goal"] == (g or "goal")], cap, True)
                 for w, g in cases]
        lines.append(f"| {label(algo)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def navigation_start_table(rows: list[dict], algo: str, cap: int) -> str:
    """Combined navigation of one algorithm, per world/goal case and start: how the trials' runs ended."""
    lines = [f"| world (goal): {_ending_head(True)} of trials | " + " | ".join(NAV_STARTS) + " |",
             "|---|" + "---|" * len(NAV_STARTS)]
    for w, g in NAV_CASES:
        cells = [_counts([r for r in rows if r["algo"] == algo and r["world"] == w and r["goal"] == (g or "goal")
                          and r["start"] == s], cap, True) for s in NAV_STARTS]
        lines.append(f"| {w} ({g or 'goal'}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)
