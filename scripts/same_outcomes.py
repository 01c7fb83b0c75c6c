"""Maintainer tool: do rerun suite records give the outcomes the committed ones gave?

Reads the reruns (``rnql-bench run ... --records RERUN.jsonl``) and the committed records
(``benchmarks/results/suite.jsonl``) and compares, run by run (task, algorithm, seed, protocol), what a
run ended with: solved, the frame of the solve, the last greedy return and the frames trained. Where a key
has several committed records the last one counts (a rerun of a cut record is appended beside it). A
rerun with no committed record is reported and counts as different. Exit 1 if any run differs.

    python scripts/same_outcomes.py benchmarks/results/same_outcomes.jsonl   # docs/benchmarks.md, "Same outcomes"
"""
from __future__ import annotations

import argparse
import sys

from torchrl_rnql.experiments.jsonlines import read_records

OUTCOME = ("solved", "frames_to_solve", "final_greedy_return", "frames")


def key(record: dict) -> tuple:
    return record["task"], record["algo"], record["seed"], record.get("protocol")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reruns", nargs="+", help="record files of the reruns (JSON Lines)")
    parser.add_argument("--committed", default="benchmarks/results/suite.jsonl")
    args = parser.parse_args(argv)
    committed = {key(r): r for r in read_records(args.committed)}
    same = differ = 0
    for path in args.reruns:
        for run in read_records(path):
            old = committed.get(key(run))
            now = tuple(run.get(f) for f in OUTCOME)
            then = tuple(old.get(f) for f in OUTCOME) if old else None
            ok = now == then
            same, differ = same + ok, differ + (not ok)
            task, algo, seed, _ = key(run)
            where = f"committed at {old['meta']['commit'][:8]}, rerun at {run['meta']['commit'][:8]}" if old else "no record"
            print(f"{'same' if ok else 'DIFFERENT'}: {task} {algo} seed {seed}: {dict(zip(OUTCOME, now))}"
                  + ("" if ok else f" against {dict(zip(OUTCOME, then)) if then else None}") + f" ({where})")
    print(f"{same} runs give the committed outcome, {differ} differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
