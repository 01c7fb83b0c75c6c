"""The "Suite v2 results" section of docs/benchmarks.md (``rnql-bench report``), from the v2 records only.

A v2 record (``protocol == "v2"``, :func:`~torchrl_rnql.bench.records.v2_record`) trained its whole
budget and was judged by its held-out final score. A cell (task x algorithm) counts each seed once:
its batched record where it has one, else its record alone; the *wall alone* column reads the records
made alone (``alone``: a batch of one, a per-seed run, a peer), the *batched wall per run* column the
batched ones (the batch's training wall over its runs).
"""
from __future__ import annotations

import statistics

from torchrl_rnql.bench.tasks import ALGOS, GYM_TASKS


def v2_runs(records) -> list[dict]:
    """The records of the v2 protocol."""
    return [r for r in records if r.get("protocol") == "v2"]


def per_seed(runs) -> list[dict]:
    """One record per seed: the batched one where there is one, else the one alone (first seen order)."""
    out: dict = {}
    for r in runs:
        if r["seed"] not in out or (out[r["seed"]].get("alone") and not r.get("alone")):
            out[r["seed"]] = r
    return list(out.values())


def _med(xs, fmt="{:,.0f}") -> str:
    return fmt.format(statistics.median(xs)) if xs else "-"


def _iqr(xs) -> str:
    """``median [q1, q3]`` (quartiles inclusive of the ends; one value: itself)."""
    if not xs:
        return "-"
    q1, _, q3 = statistics.quantiles(xs, n=4, method="inclusive") if len(xs) > 1 else (xs[0],) * 3
    return f"{statistics.median(xs):.1f} [{q1:.1f}, {q3:.1f}]"


def cell_row(task: str, algo: str, runs, full_scale: int) -> str:
    """One row of the v2 table: the v2 records ``runs`` of ``(task, algo)``."""
    seeds = per_seed(runs)
    n = len(seeds)
    hits = [r["frames_to_threshold"] for r in seeds if r.get("frames_to_threshold") is not None]
    alone = [r["wall_s"] for r in runs if r.get("alone")]
    batched = [r for r in runs if not r.get("alone")]
    sizes = sorted({r["batch"]["n"] for r in batched if r.get("batch")})
    budgets = ", ".join(f"{b:,}" for b in sorted({r["budget"] for r in seeds}))
    tag = "" if n >= full_scale else " (smoke)"
    return (f"| {task} | {algo} | {n}{tag} | {sum(bool(r['solved']) for r in seeds)}/{n} | "
            f"{_iqr([r['final_score'] for r in seeds])} | {_med(hits)} ({len(hits)}/{n} hit) | "
            f"{_med([r['auc'] for r in seeds if r.get('auc') is not None], '{:.1f}')} | "
            f"{_med([r['stays_solved'] for r in seeds if r.get('stays_solved') is not None], '{:.2f}')} | "
            f"{_med(alone, '{:.1f}')}" + (f" (N={len(alone)})" if alone else "") + " | "
            f"{_med([r['batched_wall_per_run_s'] for r in batched], '{:.1f}')}"
            + (f" (batch of {', '.join(map(str, sizes))})" if batched else "") + f" | {budgets} | "
            f"{sum(bool(r.get('error')) for r in seeds)} |")


def section(records, full_scale: int = 20) -> list[str]:
    """The markdown lines of "Suite v2 results": the v2 table, or a line saying there is no v2 record."""
    runs = v2_runs(records)
    lines = ["## Suite v2 results", ""]
    if not runs:
        return lines + ["No v2 record yet (`rnql-bench run --protocol v2`): the tables below are the v1 history.", ""]
    cells: dict = {}
    for r in runs:
        cells.setdefault((r["task"], r["algo"]), []).append(r)
    order = {name: i for i, name in enumerate(GYM_TASKS + ALGOS)}
    lines += [f"From the {len(runs)} v2 records (`protocol: \"v2\"`), the protocol above: every run trained its "
              "whole budget; *solved* and *final score* are the held-out final score (20 episodes); frames to "
              "threshold, AUC and stays solved are `records.curve_metrics` of the in-training evaluations "
              "(frames to threshold over the runs that hit it); wall times are training only (alone: the runs "
              "made alone; batched: a batch's training wall over its runs). Each seed counts once (its batched "
              "record where it has one).", "",
              "| task | algorithm | N | solved / N (final) | median final score [IQR] | median frames to threshold "
              "| median AUC | median stays solved | median wall alone s | median batched wall per run s | budget "
              "| errors |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (task, algo), cell in sorted(cells.items(), key=lambda kv: tuple(order.get(x, len(order)) for x in kv[0])):
        lines.append(cell_row(task, algo, cell, full_scale))
    return lines + [""]
