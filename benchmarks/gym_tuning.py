"""Equal tuning budgets on the gym tasks: rnql, bpql and dqn get the grid below on the tuning seeds.

rnql-robust was tuned on CartPole-v1 and Acrobot-v1 (docs/robust.md: four configurations on five
tuning seeds for Acrobot, more for CartPole). Each of rnql, bpql and dqn gets, per task, the four
configurations of :data:`GRIDS` (its untuned defaults, ``suite.BATCHED_GYM``, and three changes) on
the tuning seeds 1000-1004, as one batch of learners per configuration. ``suite.py --tuned`` then runs
each algorithm with the configuration :func:`choose` picks from these records; nobody picks by hand.
MountainCar-v0 is tuned for no algorithm (rnql-robust was not tuned there either).

    python benchmarks/gym_tuning.py run --tasks CartPole-v1 --algos dqn   # the missing cells only
    python benchmarks/gym_tuning.py table                                # the table and each choice

The records go to ``benchmarks/results/gym_tune/<task>__<algo>__<config>.json`` (suite records).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

ROOT = pathlib.Path(__file__).resolve().parent
TUNE_DIR = ROOT / "results" / "gym_tune"
TUNING_SEEDS = tuple(range(1000, 1005))
TASKS = ("CartPole-v1", "Acrobot-v1")
EVAL_EVERY = {"CartPole-v1": 1000, "Acrobot-v1": 2000}
GRIDS = {
    # the paper's RLS: one P or one per action, and more random features
    "rnql": {"default": {}, "per_action": {"covariance": "per_action"}, "L256": {"num_hidden": 256},
             "per_action_L256": {"covariance": "per_action", "num_hidden": 256}},
    # backpropagation: the step size and the width
    "bpql": {"default": {}, "lr0.01": {"lr": 0.01}, "L256": {"num_hidden": 256},
             "lr0.01_L256": {"lr": 0.01, "num_hidden": 256}},
    # DQN: the step size and how long Boltzmann exploration lasts (T reaches 0.02 after ~3.9k / ~7.8k frames)
    "dqn": {"default": {}, "lr3e-4": {"lr": 3e-4}, "decay0.9995": {"decay": 0.9995},
            "lr3e-4_decay0.9995": {"lr": 3e-4, "decay": 0.9995}},
}
"""The configurations of each algorithm, as ``suite.py --set`` overrides of its untuned options."""


class TuningError(Exception):
    """Missing, incomplete or inconsistent tuning records."""


def cell_path(task: str, algo: str, config: str, root=TUNE_DIR) -> pathlib.Path:
    return pathlib.Path(root) / f"{task}__{algo}__{config}.json"


def _load(path: pathlib.Path) -> list[dict]:
    try:
        records = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise TuningError(f"{path}: {err}") from None
    if not isinstance(records, list):
        raise TuningError(f"{path}: not a list of suite records")
    return records


def cell(task: str, algo: str, config: str, root=TUNE_DIR) -> list[dict]:
    """The records of one configuration; TuningError unless they are exactly the tuning seeds, of this
    task, algorithm and configuration (the overrides in their options)."""
    path = cell_path(task, algo, config, root)
    if not path.is_file():
        raise TuningError(f"{task} {algo} {config}: no records ({path.name}); run gym_tuning.py run")
    records = _load(path)
    seeds = sorted(r.get("seed") for r in records)
    if seeds != list(TUNING_SEEDS):
        raise TuningError(f"{path.name}: seeds {seeds}, expected the tuning seeds {list(TUNING_SEEDS)}")
    want = GRIDS[algo][config]
    for r in records:
        opts = r.get("options") or {}
        got = {k: opts.get(k, (opts.get("boltzmann") or {}).get(k)) for k in opts.get("changed", [])}
        if (r.get("task"), r.get("algo")) != (task, algo) or got != want:
            raise TuningError(f"{path.name}: a record of {r.get('task')} {r.get('algo')} with {got}, expected "
                              f"{task} {algo} with {want}")
    return sorted(records, key=lambda r: r["seed"])


def score(records: list[dict]) -> tuple:
    """The ranking key of a configuration (larger is better): solved runs, then fewer median frames to
    solve, then the mean of the last greedy evaluations."""
    solved = [r["frames_to_solve"] for r in records if r["solved"]]
    finals = [r["final_greedy_return"] for r in records if r["final_greedy_return"] is not None]
    return (len(solved), -statistics.median(solved) if solved else float("-inf"),
            statistics.fmean(finals) if finals else float("-inf"))


def choose(task: str, algo: str, root=TUNE_DIR) -> tuple[str, dict]:
    """``(config name, overrides)`` of the best configuration of ``GRIDS[algo]`` on ``task`` by
    :func:`score` (the first listed wins a tie, so the defaults win a tie with a change)."""
    if task not in TASKS or algo not in GRIDS:
        raise TuningError(f"{task} {algo}: not in the tuning grid ({list(TASKS)} x {list(GRIDS)})")
    scored = [(score(cell(task, algo, name, root)), -i, name) for i, name in enumerate(GRIDS[algo])]
    best = max(scored)[2]
    return best, dict(GRIDS[algo][best])


def table(root=TUNE_DIR) -> str:
    out = ["| task | algorithm | configuration | seeds | solved | median frames to solve | batch wall s | "
           "final greedy per seed | chosen |", "|---|---|---|---|---|---|---|---|---|"]
    for task in TASKS:
        for algo, grid in GRIDS.items():
            try:
                chosen = choose(task, algo, root)[0]
            except TuningError:
                chosen = None
            for name, over in grid.items():
                try:
                    recs = cell(task, algo, name, root)
                except TuningError as err:
                    out.append(f"| {task} | {algo} | `{name}` | - | - | - | - | {err} | |")
                    continue
                solved = [r["frames_to_solve"] for r in recs if r["solved"]]
                med = f"{statistics.median(solved):,.0f}" if solved else "-"
                finals = ", ".join("-" if r["final_greedy_return"] is None else f"{r['final_greedy_return']:g}"
                                   for r in recs)
                desc = ", ".join(f"{k}={v}" for k, v in over.items()) or "untuned defaults"
                out.append(f"| {task} | {algo} | `{name}`: {desc} | {TUNING_SEEDS[0]}-{TUNING_SEEDS[-1]} | "
                           f"{len(solved)}/{len(recs)} | {med} | {max(r['wall_s'] for r in recs):.0f} | {finals} | "
                           f"{'**chosen**' if name == chosen else ''} |")
    return "\n".join(out)


def run(tasks, algos, progress: bool = True) -> None:
    """Run every missing cell of the grid (suite.py, one batch of the tuning seeds per configuration)."""
    sys.path.insert(0, str(ROOT))
    import suite

    for task in tasks:
        for algo in algos:
            for name, over in GRIDS[algo].items():
                argv = ["--tasks", task, "--algos", algo, "--seeds", *map(str, TUNING_SEEDS),
                        "--eval_every", str(EVAL_EVERY[task]), "--json", str(cell_path(task, algo, name))]
                argv += ["--set", *(f"{k}={json.dumps(v)}" for k, v in over.items())] if over else []
                if not progress:
                    argv.append("--no_progress")
                if suite.main(argv):
                    raise TuningError(f"suite.py {' '.join(argv)} failed")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="gym_tuning.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    r.add_argument("--algos", nargs="+", default=list(GRIDS), choices=list(GRIDS))
    r.add_argument("--no_progress", action="store_true")
    sub.add_parser("table")
    ns = p.parse_args(argv)
    TUNE_DIR.mkdir(parents=True, exist_ok=True)
    try:
        if ns.cmd == "run":
            run(ns.tasks, ns.algos, not ns.no_progress)
        print(table())
    except TuningError as err:
        print(f"gym_tuning.py: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
