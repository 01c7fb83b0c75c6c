"""How long each entry point takes to answer ``--help``, against the interpreter's floor.

    python benchmarks/cli_latency.py [--repeats 5]

The floor is ``python -c pass`` (the interpreter's start-up); the reference is ``python -c "import
torch, torchrl"``, what every command paid before it could print its help when the parsers sat
behind the imports. Prints the median wall time of ``--repeats`` runs of each, and the ratios.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time


def wall(cmd: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    bindir = os.path.dirname(sys.executable)
    floor = wall([sys.executable, "-c", "pass"], args.repeats)
    heavy = wall([sys.executable, "-c", "import torch, torchrl"], args.repeats)
    print(f"| command | median s ({args.repeats} runs) | / floor | / import torch, torchrl |")
    print("|---|---|---|---|")
    print(f"| python -c pass (floor) | {floor:.3f} | 1.00 | {floor / heavy:.2f} |")
    print(f"| python -c 'import torch, torchrl' | {heavy:.3f} | {heavy / floor:.2f} | 1.00 |")
    for name in ("rnql-train", "rnql-navigate", "rnql-reproduce", "rnql-swap-dqn", "rnql-sweep"):
        t = wall([os.path.join(bindir, name), "--help"], args.repeats)
        print(f"| {name} --help | {t:.3f} | {t / floor:.2f} | {t / heavy:.2f} |")


if __name__ == "__main__":
    main()
