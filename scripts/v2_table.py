"""Maintainer tool: a study's table of rnql-robust configurations under suite v2, from its records.

A study is a folder of ``rnql-bench run --protocol v2`` records of rnql-robust, one file per
configuration (``<config>.jsonl``), on the tuning seeds. Per configuration and task it prints: solved
under the final criterion, the median and worst final score, the median frames to the threshold, the
median area under the curve and the median "stays solved", and the commits and commands the records
name. A study with a choice (``stays_solved``) also marks, per task, the configuration its objective ranks first, by
code: the most seeds solved by the final score, then the highest mean "stays solved" (a seed that never
reached the threshold counts 0), then the highest mean AUC; the preset as it is wins a tie.

    python scripts/v2_table.py input_scale      # docs/robust.md, "Input scales without a table"
    python scripts/v2_table.py stays_solved     # docs/robust.md, "Staying solved"
    python scripts/v2_table.py acrobot_v2       # docs/robust.md, "Acrobot-v1 under suite v2"
    python scripts/v2_table.py mountaincar_v2   # docs/robust.md, "MountainCar-v0 on the tuning seeds"
"""
from __future__ import annotations

import argparse
import pathlib
import statistics

from torchrl_rnql.experiments.jsonlines import read_records

STUDIES = {
    "input_scale": dict(column="input scale", choose=False, labels={
        "default": "the table (`INPUT_SCALES`)", "auto": "`\"auto\"` (space bounds, then the first frames)",
        "null": "raw inputs (`None`)"}),
    "stays_solved": dict(column="remedy", choose=True, labels={
        "base": "the preset (input_scale auto)", "ridge10": "ridge 10", "ridge100": "ridge 100",
        "rpr0.01": "ridge_per_row 0.01", "rpr0.1": "ridge_per_row 0.1", "polyak0.5": "polyak 0.5",
        "polyak0.2": "polyak 0.2", "sweeps1": "sweeps 1", "sweeps10": "sweeps 10", "L1024": "num_hidden 1024",
        "eps0.01": "eps_end 0.01", "refit100": "refit_fraction 0 (a refit every 100 frames)",
        "combined": "the best two together (see the text)"}),
    "mountaincar_v2": dict(column="algorithm, configuration", choose=False, labels={
        "base": "rnql-robust: the preset (input_scale auto)", "base_rnql": "rnql: its defaults",
        "base_bpql": "bpql: its defaults", "base_dqn": "dqn: its defaults"}),
    "acrobot_v2": dict(column="remedy", choose=True, labels={
        "base": "the preset (input_scale auto)", "eps25k": "eps_frames 25,000", "hscale2": "hidden_scale 2",
        "L1024": "num_hidden 1024"}),
}


def _median(values, fmt: str = ",.1f") -> str:
    values = [v for v in values if v is not None]
    return format(statistics.median(values), fmt) if values else "-"


def objective(recs) -> tuple:
    """The study's objective of one configuration's records (higher is better)."""
    n = len(recs)
    return (sum(r["solved"] for r in recs), sum(r["stays_solved"] or 0.0 for r in recs) / n,
            sum(r["auc"] for r in recs) / n)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=sorted(STUDIES))
    parser.add_argument("--dir", type=pathlib.Path, help="default: benchmarks/results/<study>")
    args = parser.parse_args(argv)
    study = STUDIES[args.study]
    folder = args.dir or pathlib.Path("benchmarks/results") / args.study
    cells, meta = {}, set()
    for name in study["labels"]:
        path = folder / f"{name}.jsonl"
        for record in read_records(path) if path.exists() else []:
            cells.setdefault((record["task"], name), []).append(record)
            commit = record["meta"]["commit"]
            meta.add((commit[:12] + ("-dirty" if commit.endswith("-dirty") else ""), record["meta"]["command"]))
    chosen = {}
    if study["choose"]:
        for task in sorted({t for t, _ in cells}):
            names = [n for n in study["labels"] if (task, n) in cells]  # the preset first: it wins a tie
            chosen[task] = max(names, key=lambda n: objective(cells[(task, n)]))
    rows = []
    for (task, name), recs in sorted(cells.items(), key=lambda kv: (kv[0][0], list(study["labels"]).index(kv[0][1]))):
        seeds = sorted(r["seed"] for r in recs)
        mark = " **best by the objective**" if chosen.get(task) == name else ""
        rows.append(f"| {study['labels'][name]}{mark} | {task} | {sum(r['solved'] for r in recs)}/{len(recs)} | "
                    f"{_median(r['final_score'] for r in recs)} | {min(r['final_score'] for r in recs):,.1f} | "
                    f"{_median((r['frames_to_threshold'] for r in recs), ',.0f')} | {_median(r['auc'] for r in recs)} | "
                    f"{_median((r['stays_solved'] for r in recs), '.2f')} | "
                    f"{sum(r['stays_solved'] or 0.0 for r in recs) / len(recs):.2f} | {seeds[0]}-{seeds[-1]} |")
    print(f"| {study['column']} | task | solved (final score) | median final score | worst final score | median frames "
          "to threshold | median AUC | median stays solved | mean stays solved (never: 0) | seeds |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    for commit, command in sorted(meta):
        print(f"\ncommit {commit}: {command}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
