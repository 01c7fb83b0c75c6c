"""Maintainer tool: do rerun suite records give the outcomes the committed ones gave?

Reads the reruns (``rnql-bench run ... --records RERUN.jsonl``) and the committed records
(``benchmarks/results/suite.jsonl``) and compares, run by run (task, algorithm, seed, protocol), what a
run ended with: solved, the frame of the solve, the last greedy return and the frames trained. The
committed record of a run is the one the suite's report counts (``bench.records.load_records``: the first,
unless it was cut short by another learner's divergence and rerun). A rerun with no committed record is
reported and counts as different. Exit 1 if any run differs.

    python scripts/same_outcomes.py benchmarks/results/same_outcomes.jsonl   # docs/reliability.md, "Same outcomes across code changes"
"""
from __future__ import annotations

import argparse
import sys

from torchrl_rnql.bench.records import BenchError, key, load_records

OUTCOME = ("solved", "frames_to_solve", "final_greedy_return", "frames")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reruns", nargs="+", help="record files of the reruns (JSON Lines)")
    parser.add_argument("--committed", default="benchmarks/results/suite.jsonl")
    args = parser.parse_args(argv)
    try:
        committed = {key(r): r for r in load_records(args.committed)}
        reruns = [run for path in args.reruns for run in load_records(path)]
    except BenchError as err:  # a folder, or a line that is not a run record: one line, exit 2
        print(f"same_outcomes.py: {err}", file=sys.stderr)
        return 2
    same = differ = 0
    for run in reruns:
        old = committed.get(key(run))
        now = tuple(run.get(f) for f in OUTCOME)
        then = tuple(old.get(f) for f in OUTCOME) if old else None
        ok = now == then
        same, differ = same + ok, differ + (not ok)
        task, algo, seed = run["task"], run["algo"], run["seed"]
        where = f"committed at {old['meta']['commit'][:8]}, rerun at {run['meta']['commit'][:8]}" if old else "no record"
        print(f"{'same' if ok else 'DIFFERENT'}: {task} {algo} seed {seed}: {dict(zip(OUTCOME, now))}"
              + ("" if ok else f" against {dict(zip(OUTCOME, then)) if then else None}") + f" ({where})")
    print(f"{same} runs give the committed outcome, {differ} differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
