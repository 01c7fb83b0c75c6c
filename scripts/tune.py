"""Tune every compared algorithm with the same budget on seeds disjoint from the reported ones.

    python scripts/tune.py --backend local --workers 2
    python scripts/tune.py --algos bpql dqn --out outputs/tune

Runs :func:`torchrl_rnql.experiments.tuning.tune` (one ``rnql-sweep`` per algorithm, resumable from
``<out>/<algo>/results.jsonl``) and writes the choice to torchrl_rnql/experiments/shipped/tuning.json,
which the reproduction reads (docs/results.md, "Tuning").
"""
from __future__ import annotations

import argparse
import shlex
import sys

from torchrl_rnql.experiments.tuning import SPACES, TUNING_PATH, TUNING_SEEDS, tune


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", choices=sorted(SPACES), default=None, help="default: all")
    parser.add_argument("--out", default="outputs/tune")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=TUNING_SEEDS)
    parser.add_argument("--path", default=str(TUNING_PATH), help="where the choice is written")
    parser.add_argument("--cells", default="docs/results/tuning_cells.jsonl",
                        help="where every cell's compact record is written (the raw records of the choice)")
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be >= 1")
    command = "python scripts/tune.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        tune(args.algos, out=args.out, backend=args.backend, workers=args.workers, seeds=args.seeds,
             path=args.path, cells_path=args.cells, command=command.strip())
    except ValueError as err:
        print(f"tune.py: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
