"""The paper's claims, each checked against a run's trial records: confirmed or not, and the numbers why."""
from __future__ import annotations

import math

import numpy as np

from torchrl_rnql.experiments.protocol import GOAL_TEST_STARTS
from torchrl_rnql.experiments.report.tables import censored_mean, fmt, mean_converged, rate

__all__ = ["verdicts", "yes"]


def verdicts(results: list[dict], nav_rows: list[dict], cap: int) -> dict:
    """Each of the paper's claims, checked against our numbers: ``{claim: (confirmed, evidence)}``.

    ``cap`` is the avoidance tests' step cap (the paper's 50,000 s of collision-free motion).
    """
    out = {}

    def fewer(kind, a, b, field):
        x, y = mean_converged(results, kind, a, field), mean_converged(results, kind, b, field)
        return (not math.isnan(x)) and (math.isnan(y) or x < y), x, y

    for a in ("rnql", "rnql-pa"):
        _, x, y = fewer("avoidance", a, "bpql", "train_steps")
        cx, cy = censored_mean(results, "avoidance", a), censored_mean(results, "avoidance", "bpql")
        out[f"avoidance_steps_{a}"] = (cx < cy, f"every trial, non-converged at the cap: {fmt(cx)} vs {fmt(cy)} steps; "
                                                f"converged trials only: {fmt(x)} vs {fmt(y)}; converged "
                                                f"{rate(results, 'avoidance', a):.0%} vs {rate(results, 'avoidance', 'bpql'):.0%}")
        ok_time, x, y = fewer("avoidance", a, "bpql", "train_time_s")
        out[f"avoidance_time_{a}"] = (ok_time, f"{fmt(x, 2)} s vs {fmt(y, 2)} s")
        ok_g, x, y = fewer("goal_seeking", a, "bpql", "train_steps")
        cx, cy = censored_mean(results, "goal_seeking", a), censored_mean(results, "goal_seeking", "bpql")
        out[f"goal_steps_{a}"] = (ok_g and cx < cy, f"converged trials: {fmt(x)} vs {fmt(y)} steps; every trial: "
                                                   f"{fmt(cx)} vs {fmt(cy)}; converged "
                                                   f"{rate(results, 'goal_seeking', a):.0%} vs {rate(results, 'goal_seeking', 'bpql'):.0%}")
        starts = ["train", *GOAL_TEST_STARTS]

        def moving(algo, start):
            vals = [r["tests"][start]["steps"] for r in results
                    if r["kind"] == "goal_seeking" and r["algo"] == algo and r["tests"] and r["tests"][start]["reached"]]
            return float(np.mean(vals)) if vals else math.nan

        pairs = [(moving(a, st), moving("bpql", st)) for st in starts]
        out[f"goal_moving_{a}"] = (all(p < q for p, q in pairs),
                                   ", ".join(f"{st} {fmt(p)} vs {fmt(q)}" for st, (p, q) in zip(starts, pairs)))

    def all_at_cap(algo, world):
        runs = [t for r in results if r["kind"] == "avoidance" and r["algo"] == algo
                for k, t in r["tests"].items() if k.startswith(world + "/")]
        return sum(t["steps"] >= cap for t in runs), len(runs)

    for a in ("rnql", "rnql-pa"):
        parts, ok = [], True
        for w in ("complex", "maze"):
            n, tot = all_at_cap(a, w)
            ok &= n == tot
            parts.append(f"{w}: {n}/{tot} runs at {cap:,}")
        out[f"generalisation_{a}"] = (ok, "; ".join(parts))
    ok_lsqi, x, y = fewer("avoidance", "rnql-pa", "rnql-pa-original", "train_steps")
    out["lsqi_faster"] = (ok_lsqi, f"converged {rate(results, 'avoidance', 'rnql-pa'):.0%} vs "
                                   f"{rate(results, 'avoidance', 'rnql-pa-original'):.0%}; {fmt(x)} vs {fmt(y)} steps "
                                   "(means over converged trials)")
    for a in ("rnql", "rnql-pa"):
        sub = [r for r in nav_rows if r["algo"] == a]
        out[f"nav_all_{a}"] = (bool(sub) and all(r["reached"] for r in sub),
                               f"{sum(r['reached'] for r in sub)}/{len(sub)} runs reached the goal")
    sub = [r for r in nav_rows if r["algo"] == "bpql"]
    simple = [r for r in sub if r["world"] == "simple"]
    other = [r for r in sub if r["world"] != "simple"]
    out["nav_bpql_simple_only"] = (bool(simple) and all(r["reached"] for r in simple) and not all(r["reached"] for r in other),
                                   f"simple {sum(r['reached'] for r in simple)}/{len(simple)}, "
                                   f"complex+maze {sum(r['reached'] for r in other)}/{len(other)}")
    return out


def yes(flag) -> str:
    """A verdict ``(confirmed, evidence)`` as the page writes it: bold "confirmed" or "not confirmed"."""
    return "**confirmed**" if flag[0] else "**not confirmed**"
