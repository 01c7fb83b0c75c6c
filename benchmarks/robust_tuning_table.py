"""The tuning tables of docs/robust.md from the suite's records of tuning runs (seeds 1000 and up).

    python benchmarks/robust_tuning_table.py benchmarks/results/robust_tune/*.json

One row per (task, configuration): the record file (named for what it tried; the preset's defaults
are those of the commit in each record's ``meta``) and the preset fields a run changed (``options.changed``), the
seeds, solved/N, the median frames to solve, the batch's training wall time (the seeds of a cell
ran as one batch: the longest learner's), and each seed's last greedy evaluation. Every number is
read from the records. For the robot tasks a second table sums each configuration up: avoidance and goal
seeking solved, and the navigation runs of the three worlds by how they ended.
"""
from __future__ import annotations

import json
import pathlib
import statistics
import sys


def rows(records: list[dict]) -> list[str]:
    cells: dict = {}
    for r in records:
        opts = r.get("options") or {}
        changed = ", ".join(f"{k}={opts[k]}" for k in opts.get("changed", []))
        name = f"`{r['file']}`" + (f": {changed}" if changed else "")
        cells.setdefault((r["task"], name), []).append(r)
    out = ["| task | configuration | seeds | solved | median frames to solve | batch wall s | final greedy per seed |",
           "|---|---|---|---|---|---|---|"]
    for (task, changed), runs in cells.items():
        runs.sort(key=lambda r: r["seed"])
        solved = [r["frames_to_solve"] for r in runs if r["solved"]]
        seeds = [r["seed"] for r in runs]
        wall = max(r["wall_s"] for r in runs)  # the cell's seeds were one batch: its wall time
        best = ", ".join(f"{r['final_greedy_return']:g}" for r in runs)
        span = f"{min(seeds)}-{max(seeds)}" if seeds == list(range(min(seeds), max(seeds) + 1)) else str(seeds)
        out.append(f"| {task} | {changed} | {span} | {len(solved)}/{len(runs)} | "
                   f"{statistics.median(solved):,.0f} | {wall:.0f} | {best} |" if solved else
                   f"| {task} | {changed} | {span} | 0/{len(runs)} | - | {wall:.0f} | {best} |")
    return out


def robot_rows(records: list[dict]) -> list[str]:
    """Per robot configuration (a record file): avoidance and goal seeking solved, and the navigation
    runs of all three worlds by how they ended (reached, collision, cap)."""
    files: dict = {}
    for r in records:
        if r["task"].startswith("RNQL/"):
            files.setdefault(r["file"], []).append(r)
    if not files:
        return []
    out = ["| configuration | avoidance solved | goal seeking solved | navigation runs reached | collisions | caps |",
           "|---|---|---|---|---|---|"]
    for name, runs in files.items():
        def solved(task):
            xs = [r["solved"] for r in runs if r["task"] == task]
            return f"{sum(xs)}/{len(xs)}" if xs else "-"
        nav = [x for r in runs if r["task"].startswith("RNQL/Navigation") for x in r.get("runs", [])]
        reached = sum(x["reached"] for x in nav)
        collided = sum(x["collision"] and not x["reached"] for x in nav)
        out.append(f"| `{name}` | {solved('RNQL/Avoidance-v0')} | {solved('RNQL/GoalSeeking-v0')} | "
                   f"{reached}/{len(nav)} | {collided} | {len(nav) - reached - collided} |")
    return out


def main(argv=None) -> int:
    paths = sys.argv[1:] if argv is None else list(argv)
    if not paths:
        print("robust_tuning_table.py: error: give the tuning record files", file=sys.stderr)
        return 2
    records = []
    for p in paths:
        try:
            records += [dict(r, file=pathlib.Path(p).stem) for r in json.loads(pathlib.Path(p).read_text())]
        except (OSError, json.JSONDecodeError) as err:
            print(f"robust_tuning_table.py: error: {p}: {err}", file=sys.stderr)
            return 2
    if any(r["seed"] < 1000 for r in records):
        print("robust_tuning_table.py: error: a record has a reported seed (< 1000)", file=sys.stderr)
        return 2
    print("\n".join(rows(records)))
    robot = robot_rows(records)
    if robot:
        print("\n" + "\n".join(robot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
