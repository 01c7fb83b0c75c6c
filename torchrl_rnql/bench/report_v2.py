"""The "Suite v2 results" section of docs/benchmarks.md (``rnql-bench report``), from the v2 records only.

A v2 record (``protocol == "v2"``, :func:`~torchrl_rnql.bench.records.v2_record`) trained its whole
budget and was judged by its held-out final score. A cell (task x algorithm) counts each seed once:
its batched record where it has one that trained the whole budget, else its record alone; the *wall alone* column reads the records
made alone (``alone``: a batch of one, a per-seed run, a peer), the *batched wall per run* column the
batched ones (the batch's training wall over its runs). One figure per task shows each algorithm's
learning curve: the median and the interquartile band over its seeds (:func:`plot_curves`).
"""
from __future__ import annotations

import os
import pathlib
import statistics

from torchrl_rnql.bench.tasks import ALGOS, GYM_TASKS, THRESHOLDS


def v2_runs(records) -> list[dict]:
    """The records of the v2 protocol."""
    return [r for r in records if r.get("protocol") == "v2"]


def _rank(r) -> tuple:
    """A seed's record to count, best first: one that trained its whole budget (a batch stopped by another
    learner's divergence cut its learners short), then a batched one, then the first seen."""
    return (r["frames"] >= r["budget"], not r.get("alone"))


def per_seed(runs) -> list[dict]:
    """One record per seed (first seen order of the seeds): the one that trained its whole budget, batched
    where both did (:func:`_rank`); a run alone counts where its batch was cut short."""
    out: dict = {}
    for r in runs:
        if r["seed"] not in out or _rank(r) > _rank(out[r["seed"]]):
            out[r["seed"]] = r
    return list(out.values())


def _med(xs, fmt="{:,.0f}") -> str:
    return fmt.format(statistics.median(xs)) if xs else "-"


def quartiles(xs) -> tuple:
    """``(q1, median, q3)`` (quartiles inclusive of the ends; one value: itself three times)."""
    q1, _, q3 = statistics.quantiles(xs, n=4, method="inclusive") if len(xs) > 1 else (xs[0],) * 3
    return q1, statistics.median(xs), q3


def _iqr(xs, fmt="{:,.1f}") -> str:
    """``median [q1, q3]``."""
    if not xs:
        return "-"
    q1, med, q3 = quartiles(xs)
    return f"{fmt.format(med)} [{fmt.format(q1)}, {fmt.format(q3)}]"


def curve_quartiles(runs) -> tuple[list, list, list, list]:
    """``(frames, q1, median, q3)`` of the runs' in-training evaluations, at each frame that at least half of
    the runs evaluated at (an algorithm evaluates every ``eval_every`` frames and at the end of training)."""
    at: dict = {}
    for r in runs:
        for frame, score in r["curve"]:
            at.setdefault(int(frame), []).append(float(score))
    frames = [f for f in sorted(at) if 2 * len(at[f]) >= len(runs)]
    qs = [quartiles(at[f]) for f in frames]
    return frames, [q[0] for q in qs], [q[1] for q in qs], [q[2] for q in qs]


def plot_curves(task: str, cells: dict, path: pathlib.Path) -> pathlib.Path:
    """One task's learning curves: per algorithm (``cells``: algo -> v2 runs, one per seed), the median and
    the interquartile band of the greedy evaluations over its seeds; the threshold dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for algo in sorted(cells, key=lambda a: ALGOS.index(a) if a in ALGOS else len(ALGOS)):
        frames, q1, med, q3 = curve_quartiles(cells[algo])
        (line,) = ax.plot(frames, med, "-", label=f"{algo} (N={len(cells[algo])})")
        ax.fill_between(frames, q1, q3, alpha=0.2, color=line.get_color())
    if task in THRESHOLDS:
        ax.axhline(THRESHOLDS[task], color="k", ls="--", lw=0.8, label="threshold")
    ax.set_xlabel("frames")
    ax.set_ylabel("greedy mean return (10 episodes)")
    ax.set_title(f"{task} (suite v2): median and interquartile band over seeds")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write_bytes(path, lambda f: fig.savefig(f, dpi=100, format="png", metadata={"Software": None}))
    plt.close(fig)
    return path


def cell_row(task: str, algo: str, runs, full_scale: int) -> str:
    """One row of the v2 table: the v2 records ``runs`` of ``(task, algo)``."""
    seeds = per_seed(runs)
    n = len(seeds)
    hits = [r["frames_to_threshold"] for r in seeds if r.get("frames_to_threshold") is not None]
    alone = [r["wall_s"] for r in runs if r.get("alone")]
    batched = [r for r in runs if not r.get("alone") and r["frames"] >= r["budget"]]
    sizes = sorted({r["batch"]["n"] for r in batched if r.get("batch")})
    budgets = ", ".join(f"{b:,}" for b in sorted({r["budget"] for r in seeds}))
    tag = "" if n >= full_scale else " (smoke)"
    return (f"| {task} | {algo} | {n}{tag} | {sum(bool(r['solved']) for r in seeds)}/{n} | "
            f"{_iqr([r['final_score'] for r in seeds])} | {_iqr(hits, '{:,.0f}')} ({len(hits)}/{n} hit) | "
            f"{_med([r['auc'] for r in seeds if r.get('auc') is not None], '{:.1f}')} | "
            f"{_med([r['stays_solved'] for r in seeds if r.get('stays_solved') is not None], '{:.2f}')} | "
            f"{_iqr(alone)}" + (f" (N={len(alone)})" if alone else "") + " | "
            f"{_med([r['batched_wall_per_run_s'] for r in batched], '{:.1f}')}"
            + (f" (batch of {', '.join(map(str, sizes))})" if batched else "") + f" | {budgets} | "
            f"{sum(bool(r.get('error')) for r in seeds)} |")


def speed_lines(cells: dict) -> list[str]:
    """How fast the machine ran when each cell's wall times were measured: the records' ``meta.speed_ref_s``
    (:func:`~torchrl_rnql.bench.records.speed_reference`), alone and batched, per ``(task, algo)``."""
    out, without = [], 0
    for (task, algo), runs in cells.items():
        parts = []
        for what, rs in (("alone", [r for r in runs if r.get("alone")]), ("batched", [r for r in runs if not r.get("alone")])):
            measured = [r["meta"] for r in rs if r.get("meta", {}).get("speed_ref_s") is not None]
            refs = sorted(m["speed_ref_s"] for m in measured)
            without += len(rs) - len(refs)
            if refs:
                loads = sorted(m["load_avg"][0] for m in measured if m.get("load_avg"))
                load = f"; 1-min load at the end {statistics.median(loads):.1f} [{loads[0]:.1f}, {loads[-1]:.1f}]" \
                    if loads else ""
                parts.append(f"{what} {len(refs)}/{len(rs)} records, median {statistics.median(refs):.4f} s "
                             f"[{refs[0]:.4f}, {refs[-1]:.4f}]{load}")
        if parts:
            out.append(f"- {task} {algo}: " + "; ".join(parts))
    return out + [f"- {without} records were made before the reference was recorded."] if without else out


def targets(cells: dict, full_scale: int = 20) -> list[str]:
    """The protocol's targets for rnql-robust (``protocol_v2.TARGETS``), each judged from the v2 records of
    ``cells`` (``(task, algo) -> runs``): the solved count within the budget, then against every peer with
    records on the task the success rate, the median frames to the threshold (at most half the peer's)
    and the median wall alone (at most a third of the peer's). A cell under ``full_scale`` seeds is open."""
    from torchrl_rnql.bench.protocol_v2 import TARGETS

    def med(xs):
        xs = [x for x in xs if x is not None]
        return statistics.median(xs) if xs else None

    out = []
    for task, need, cap in TARGETS:
        ours = per_seed(cells.get((task, "rnql-robust"), []))
        if not ours:
            continue
        n, ok = len(ours), sum(bool(r["solved"]) and (cap is None or r["budget"] <= cap) for r in ours)
        status = ("met" if ok * full_scale >= need * n else "**missed**") if n >= full_scale else "open (smoke)"
        out.append(f"- {task}: rnql-robust {ok}/{n} solved within {cap:,} frames (target {need}/{full_scale}): {status}")
        o_rate, o_frames = ok / n, med(r["frames_to_threshold"] for r in ours)
        o_wall = med(r["wall_s"] for r in cells[(task, "rnql-robust")] if r.get("alone"))
        for algo in (a for a in ALGOS if a != "rnql-robust" and (task, a) in cells):
            peer = per_seed(cells[(task, algo)])
            p_rate = sum(bool(r["solved"]) for r in peer) / len(peer)
            p_frames = med(r["frames_to_threshold"] for r in peer)
            p_wall = med(r["wall_s"] for r in cells[(task, algo)] if r.get("alone"))
            checks = [("success", o_rate >= p_rate, f"{100 * o_rate:.0f}% against {100 * p_rate:.0f}%")]
            if o_frames is not None and p_frames is not None:
                checks.append(("frames", o_frames <= p_frames / 2, f"median {o_frames:,.0f} against {p_frames:,.0f}"))
            if o_wall is not None and p_wall is not None:
                checks.append(("wall alone", o_wall <= p_wall / 3, f"median {o_wall:.1f} s against {p_wall:.1f} s "
                               f"({o_wall / p_wall:.2f}x)"))
            small = " (smoke)" if min(n, len(peer)) < full_scale else ""
            out.append(f"  - against {algo} (N={len(peer)}){small}: " + "; ".join(
                f"{name} {'met' if good else '**missed**'} ({why})" for name, good, why in checks))
    return out


def section(records, full_scale: int = 20, figures=None, page_dir=None) -> list[str]:
    """The markdown lines of "Suite v2 results": the v2 table and, with ``figures`` (a folder) and
    ``page_dir`` (where the page goes), one learning-curve figure per task; or a line saying there is
    no v2 record."""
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
              "made alone; batched: a batch's training wall over its runs, for batches that trained the whole "
              "budget). Each seed counts once (its batched record where that trained the whole budget, else its "
              "record alone: a batch stops when one of its learners diverges). A run alone is one process and one thread; on this 2-core machine other jobs often ran beside "
              "it (each record's `meta.load_avg` is the load when it ended; \"Machine speed\" below gives it per "
              "cell where recorded: a 1-min load above 2 means more jobs than cores).", "",
              "| task | algorithm | N | solved / N (final) | median final score [IQR] | median frames to threshold "
              "[IQR] | median AUC | median stays solved | median wall alone s [IQR] | median batched wall per run s "
              "| budget | errors |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (task, algo), cell in sorted(cells.items(), key=lambda kv: tuple(order.get(x, len(order)) for x in kv[0])):
        lines.append(cell_row(task, algo, cell, full_scale))
    lines.append("")
    lines += ["**Machine speed.** This shared machine runs at different speeds on different days (a whole "
              "reproduction's `--quick` took 20 s on one day and 47-54 s on others), so wall times of records made "
              "on different days compare only with care. A record made since the speed reference was added "
              "carries `meta.speed_ref_s`: the seconds of one fixed single-threaded workload measured when its "
              "command started (`records.speed_reference`; lower is faster). Per cell, the records that carry it:",
              "", *speed_lines(dict(sorted(cells.items(), key=lambda kv: tuple(order.get(x, len(order)) for x in kv[0])))),
              ""]
    goals = targets(cells, full_scale)
    if goals:
        lines += ["**Targets** (the protocol's, judged from these records; a peer's frames and wall time are its "
                  "medians, frames to threshold over the runs that hit it):", "", *goals, "",
                  "What was tried where rnql-robust misses a v2 target, all on the tuning seeds 1000-1009: "
                  "[robust.md](robust.md), \"Staying solved\" (ridge, a growing ridge, Polyak-averaged beta, "
                  "sweeps, L = 1024, late exploration, refit spacing, on CartPole-v1 and Acrobot-v1) and "
                  "\"Acrobot-v1 under suite v2\" (longer exploration, smoother features, L = 1024) and "
                  "\"MountainCar-v0 on the tuning seeds\" (every tuned algorithm at its defaults; no remedy "
                  "tried there yet).", ""]
    for task in sorted({t for t, _ in cells}, key=lambda t: order.get(t, len(order))) if figures is not None else []:
        mine = {a: per_seed(c) for (t, a), c in cells.items() if t == task}
        fig = plot_curves(task, mine, pathlib.Path(figures) / f"v2_{task.replace('/', '_').replace(':', '_')}.png")
        lines += [f"![{task}, suite v2]({pathlib.Path(os.path.relpath(fig, page_dir)).as_posix()})", ""]
    return lines
