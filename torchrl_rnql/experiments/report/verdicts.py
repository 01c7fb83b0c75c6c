"""The paper's claims, each checked against a run's trial records: confirmed or not, and the numbers why.

Each verdict is decided on one subset of the records, named in its evidence, and uses that subset
for every number it compares: the training claims count every trial that started, a non-converged
one at the steps and time it ran (the cap), so that rare quick successes cannot win; the moving-step
claims average the runs that reached the goal; the run-count claims count every run. A claim whose
algorithms are not in the records is left out.
"""
from __future__ import annotations

import math

import numpy as np

from torchrl_rnql.experiments.protocol import GOAL_TEST_STARTS
from torchrl_rnql.experiments.report.tables import censored_mean, fmt, started

__all__ = ["verdicts", "yes"]

EVERY_TRIAL = "over every trial that started, a non-converged one counted at the cap"


def _less(x: float, y: float) -> bool:
    return (not math.isnan(x)) and (math.isnan(y) or x < y)


def verdicts(results: list[dict], nav_rows: list[dict], cap: int) -> dict:
    """Each of the paper's claims, checked against our numbers: ``{claim: (confirmed, evidence)}``.

    ``cap`` is the avoidance tests' step cap (the paper's 50,000 s of collision-free motion).
    """
    out = {}
    have = {(r["kind"], r["algo"]) for r in results}

    def conv(kind, algo):
        rows = [r for r in results if r["kind"] == kind and r["algo"] == algo]
        return f"{sum(r['converged'] for r in rows)}/{len(rows)}"

    def compare(kind, a, b, fields):
        """``(a less than b in every field, evidence)``, both over every trial that started."""
        ok, parts = True, []
        for field, unit, digits in fields:
            x, y = censored_mean(results, kind, a, field), censored_mean(results, kind, b, field)
            ok &= _less(x, y)
            parts.append(f"{fmt(x, digits)}{unit} vs {fmt(y, digits)}{unit}")
        n_a, n_b = len(started(results, kind, a)), len(started(results, kind, b))
        return ok, (f"{EVERY_TRIAL} ({n_a} vs {n_b} trials; converged {conv(kind, a)} vs {conv(kind, b)}): "
                    + "; ".join(parts))

    steps, time = ("train_steps", " steps", 0), ("train_time_s", " s", 2)
    starts = ["train", *GOAL_TEST_STARTS]

    def moving(algo, start):
        vals = [r["tests"][start]["steps"] for r in results if r["kind"] == "goal_seeking" and r["algo"] == algo
                and r["tests"] and r["tests"][start].get("reached", False)]
        return float(np.mean(vals)) if vals else math.nan, len(vals)

    def at_cap(algo, world):
        runs = [t for r in results if r["kind"] == "avoidance" and r["algo"] == algo
                for k, t in r["tests"].items() if k.startswith(world + "/")]
        return sum(t["steps"] >= cap and not t.get("collision", False) and not t.get("stalled", False)
                   for t in runs), len(runs)

    for a in ("rnql", "rnql-pa"):
        if {("avoidance", a), ("avoidance", "bpql")} <= have:
            out[f"avoidance_steps_{a}"] = compare("avoidance", a, "bpql", [steps])
            out[f"avoidance_time_{a}"] = compare("avoidance", a, "bpql", [time])
        if {("goal_seeking", a), ("goal_seeking", "bpql")} <= have:
            out[f"goal_steps_{a}"] = compare("goal_seeking", a, "bpql", [steps, time])
            pairs = [(moving(a, st), moving("bpql", st)) for st in starts]
            out[f"goal_moving_{a}"] = (
                all(_less(p, q) for (p, _), (q, _) in pairs),
                "means over the trials that reached the goal: " + ", ".join(
                    f"{st} {fmt(p)} ({n}) vs {fmt(q)} ({m})" for st, ((p, n), (q, m)) in zip(starts, pairs)))
        if ("avoidance", a) in have:
            parts, ok = [], True
            for w in ("complex", "maze"):
                n, tot = at_cap(a, w)
                ok &= n == tot
                parts.append(f"{w}: {n}/{tot} runs at {cap:,}")
            out[f"generalisation_{a}"] = (ok, "every test run: " + "; ".join(parts))
    if {("avoidance", "rnql-pa"), ("avoidance", "rnql-pa-original")} <= have:
        out["lsqi_faster"] = compare("avoidance", "rnql-pa", "rnql-pa-original", [steps, time])
    nav_algos = {r["algo"] for r in nav_rows}
    for a in ("rnql", "rnql-pa"):
        if a in nav_algos:
            sub = [r for r in nav_rows if r["algo"] == a]
            out[f"nav_all_{a}"] = (all(r["reached"] for r in sub),
                                   f"every run: {sum(r['reached'] for r in sub)}/{len(sub)} reached the goal")
    if "bpql" in nav_algos:
        sub = [r for r in nav_rows if r["algo"] == "bpql"]
        simple = [r for r in sub if r["world"] == "simple"]
        other = [r for r in sub if r["world"] != "simple"]
        out["nav_bpql_simple_only"] = (
            bool(simple) and all(r["reached"] for r in simple) and not all(r["reached"] for r in other),
            f"every run: simple {sum(r['reached'] for r in simple)}/{len(simple)}, "
            f"complex+maze {sum(r['reached'] for r in other)}/{len(other)}")
    return out


def yes(flag) -> str:
    """A verdict ``(confirmed, evidence)`` as the page writes it: bold "confirmed" or "not confirmed"."""
    return "**confirmed**" if flag[0] else "**not confirmed**"
