"""Maintainer tool: the input-scale table of docs/robust.md ("Input scales without a table") from its records.

Reads ``benchmarks/results/input_scale/<config>.jsonl`` (``rnql-bench run --protocol v2`` records of
rnql-robust, one file per input-scale rule) and prints, per rule and task: solved under the final
criterion, the median final score, frames to the threshold, area under the curve and "stays solved",
and the commits and commands the records name.

    python scripts/input_scale_table.py [--dir benchmarks/results/input_scale]
"""
from __future__ import annotations

import argparse
import pathlib
import statistics

from torchrl_rnql.experiments.jsonlines import read_records

LABELS = {"default": "the table (`INPUT_SCALES`)", "auto": "`\"auto\"` (space bounds, then the first frames)",
          "null": "raw inputs (`None`)"}


def _median(values, fmt: str = ",.1f") -> str:
    values = [v for v in values if v is not None]
    return format(statistics.median(values), fmt) if values else "-"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=pathlib.Path, default=pathlib.Path("benchmarks/results/input_scale"))
    args = parser.parse_args(argv)
    rows, meta = [], set()
    for name in LABELS:
        path = args.dir / f"{name}.jsonl"
        if not path.exists():
            continue
        by_task: dict[str, list[dict]] = {}
        for record in read_records(path):
            by_task.setdefault(record["task"], []).append(record)
            commit = record["meta"]["commit"]
            meta.add((commit[:12] + ("-dirty" if commit.endswith("-dirty") else ""), record["meta"]["command"]))
        for task, recs in sorted(by_task.items()):
            seeds = sorted(r["seed"] for r in recs)
            rows.append(f"| {LABELS[name]} | {task} | {sum(r['solved'] for r in recs)}/{len(recs)} | "
                        f"{_median(r['final_score'] for r in recs)} | {min(r['final_score'] for r in recs):,.1f} | "
                        f"{_median((r['frames_to_threshold'] for r in recs), ',.0f')} | {_median(r['auc'] for r in recs)} | "
                        f"{_median((r['stays_solved'] for r in recs), '.2f')} | {seeds[0]}-{seeds[-1]} |")
    print("| input scale | task | solved (final score) | median final score | worst final score | median frames to "
          "threshold | median AUC | median stays solved | seeds |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    for commit, command in sorted(meta):
        print(f"\ncommit {commit}: {command}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
