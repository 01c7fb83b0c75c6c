"""LSQI vs the original OS-ELM start over L x N0, 20 seeds per cell (docs/results.md).

    python scripts/sensitivity.py --workers 2 --records docs/results/sensitivity.jsonl

Runs :func:`torchrl_rnql.experiments.sensitivity.run_sensitivity`; an interrupted run resumes from
the records file. The reproduction page renders the table from that file.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import sys

from torchrl_rnql.experiments.sensitivity import HIDDEN, MULTIPLES, run_sensitivity


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--records", default="docs/results/sensitivity.jsonl")
    parser.add_argument("--out", default="outputs/sensitivity", help="the trials' modules")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--hidden", type=int, nargs="+", default=HIDDEN)
    parser.add_argument("--multiples", type=float, nargs="+", default=MULTIPLES)
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="default: the reported 0-19")
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be >= 1")
    if any(h < 1 for h in args.hidden) or any(m <= 0 for m in args.multiples):
        parser.error("--hidden must be >= 1 and --multiples > 0")
    run_sensitivity(args.records, out=args.out, seeds=args.seeds, workers=args.workers, hidden=args.hidden,
                    multiples=args.multiples)
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    # the command beside the records: the results page names it under the table
    meta = pathlib.Path(args.records).with_suffix(".json")
    command = "python scripts/sensitivity.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    atomic_write_bytes(meta, lambda f: f.write(json.dumps({"command": command.strip()}).encode()))
    print(f"wrote {meta}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
