"""Tuning on the gym tasks: equal budgets for rnql, bpql and dqn, and the robust preset's tuning tables.

rnql-robust was tuned on CartPole-v1 and Acrobot-v1 (docs/robust.md: 74 runs over 17 configurations
on CartPole, 4 configurations x 5 seeds on Acrobot). Each of rnql, bpql and dqn gets the
configurations of :data:`GRIDS` (its untuned defaults, ``bench.tasks.BATCHED_GYM``, and changes of
them): 15 on CartPole-v1 and 4 on Acrobot-v1, each on the tuning seeds 1000-1004 as one batch of
learners. ``rnql-bench run --tuned`` then runs each algorithm with the configuration :func:`choose`
picks from these records; nobody picks by hand. MountainCar-v0 is tuned for no algorithm
(rnql-robust was not tuned there either).

    rnql-bench tune --tasks CartPole-v1 --algos dqn   # the missing cells only, then the table
    rnql-bench tune --table_only                      # the table and each choice

The records go to ``<dir>/<task>__<algo>__<config>.jsonl`` (suite records; ``--dir`` defaults to
``benchmarks/results/gym_tune``). :func:`robust_rows` and :func:`robot_rows` are the tuning tables of
docs/robust.md, from the suite's records of the robust preset's tuning runs (``rnql-bench robust-table``).
"""
from __future__ import annotations

import pathlib
import statistics

from torchrl_rnql.bench.records import BenchError, load_records

TUNE_DIR = pathlib.Path("benchmarks", "results", "gym_tune")
"""The default folder of the tuning cells (relative to the working directory: the repository's root)."""
TUNING_SEEDS = tuple(range(1000, 1005))
TASKS = ("CartPole-v1", "Acrobot-v1")
EVAL_EVERY = {"CartPole-v1": 1000, "Acrobot-v1": 2000}
BASE = {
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
_D = {"decay": 0.9995}
CARTPOLE_MORE = {
    # a second round: rnql-robust had 74 CartPole tuning runs (17 configurations, docs/robust.md), so each
    # algorithm gets 11 more here, 15 x 5 = 75 runs; set before any of them ran, around the first round's best
    "rnql": {"L512": {"num_hidden": 512}, "alpha0.1": {"alpha": 0.1}, "alpha10": {"alpha": 10.0},
             "forget0.999": {"forgetting": 0.999}, "forget0.99": {"forgetting": 0.99},
             "N0_500": {"init_samples": 500}, "decay0.9995": dict(_D), "hscale0.3": {"hidden_scale": 0.3},
             "hscale3": {"hidden_scale": 3.0}, "tanh": {"activation": "tanh"},
             "L256_forget0.999": {"num_hidden": 256, "forgetting": 0.999}},
    "bpql": {"lr0.1": {"lr": 0.1}, "lr0.003": {"lr": 0.003}, "decay0.9995": dict(_D),
             "hscale0.3": {"hidden_scale": 0.3}, "hscale3": {"hidden_scale": 3.0}, "tanh": {"activation": "tanh"},
             "lr0.003_L256": {"lr": 0.003, "num_hidden": 256},
             "lr0.01_L256_decay0.9995": {"lr": 0.01, "num_hidden": 256, **_D},
             "lr0.01_L256_tanh": {"lr": 0.01, "num_hidden": 256, "activation": "tanh"},
             "lr0.01_L512": {"lr": 0.01, "num_hidden": 512},
             "lr0.01_L256_hscale0.3": {"lr": 0.01, "num_hidden": 256, "hidden_scale": 0.3}},
    "dqn": {"decay0.9998": {"decay": 0.9998}, "decay0.9995_tu100": {**_D, "target_update": 100},
            "decay0.9995_tu2000": {**_D, "target_update": 2000}, "decay0.9995_bs128": {**_D, "batch_size": 128},
            "decay0.9995_cells64": {**_D, "dqn_cells": [64, 64]},
            "decay0.9995_cells256": {**_D, "dqn_cells": [256, 256]}, "decay0.9995_lr3e-3": {**_D, "lr": 3e-3},
            "decay0.9995_replay10k": {**_D, "replay_size": 10_000},
            "decay0.9995_tmin0.05": {**_D, "temperature_min": 0.05},
            "decay0.9995_tmin0.005": {**_D, "temperature_min": 0.005},
            "decay0.9995_tu100_bs128": {**_D, "target_update": 100, "batch_size": 128}},
}
GRIDS = {"CartPole-v1": {a: {**BASE[a], **CARTPOLE_MORE[a]} for a in BASE}, "Acrobot-v1": BASE}
"""``GRIDS[task][algo]``: the configurations, as ``rnql-bench run --set`` overrides of the untuned options."""


class TuningError(BenchError):
    """Missing, incomplete or inconsistent tuning records."""


def cell_path(task: str, algo: str, config: str, root=TUNE_DIR) -> pathlib.Path:
    return pathlib.Path(root) / f"{task}__{algo}__{config}.jsonl"


def cell(task: str, algo: str, config: str, root=TUNE_DIR) -> list[dict]:
    """The records of one configuration; TuningError unless they are exactly the tuning seeds, of this
    task, algorithm and configuration (the overrides in their options)."""
    path = cell_path(task, algo, config, root)
    if not path.is_file():
        raise TuningError(f"{task} {algo} {config}: no records ({path.name} in {root}); run rnql-bench tune")
    records = load_records(path)
    seeds = sorted(r.get("seed") for r in records)
    if seeds != list(TUNING_SEEDS):
        raise TuningError(f"{path.name}: seeds {seeds}, expected the tuning seeds {list(TUNING_SEEDS)}")
    want = GRIDS[task][algo][config]
    for r in records:
        opts = r.get("options") or {}
        got = {k: opts.get(k, (opts.get("boltzmann") or {}).get(k)) for k in opts.get("changed", [])}
        got = {k: list(v) if isinstance(v, tuple) else v for k, v in got.items()}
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
    if task not in GRIDS or algo not in GRIDS[task]:
        raise TuningError(f"{task} {algo}: not in the tuning grid ({list(GRIDS)} x {list(BASE)})")
    grid = GRIDS[task][algo]
    scored = [(score(cell(task, algo, name, root)), -i, name) for i, name in enumerate(grid)]
    best = max(scored)[2]
    return best, dict(grid[best])


def table(root=TUNE_DIR) -> str:
    out = ["| task | algorithm | configuration | seeds | solved | median frames to solve | batch wall s | "
           "final greedy per seed | chosen |", "|---|---|---|---|---|---|---|---|---|"]
    for task in TASKS:
        for algo, grid in GRIDS[task].items():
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


def run(tasks, algos, root=TUNE_DIR, progress: bool = True, argv=None) -> None:
    """Run every missing cell of the grid (one batch of the tuning seeds per configuration)."""
    from torchrl_rnql.bench.suite import SuiteOptions, run_suite

    for task in tasks:
        for algo in algos:
            for name, over in GRIDS[task][algo].items():
                options = SuiteOptions(tasks=[task], algos=[algo], seeds=list(TUNING_SEEDS), eval_every=EVAL_EVERY[task],
                                       records=str(cell_path(task, algo, name, root)), overrides=dict(over),
                                       progress=progress)
                run_suite(options, argv=argv)


# ------------------------------------------------------------------- the robust preset's tuning tables
def robust_rows(records: list[dict]) -> list[str]:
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


def robust_table(paths) -> str:
    """docs/robust.md's tuning tables of the record files ``paths`` (each named for what it tried; seeds
    1000 and up only): :func:`robust_rows`, then :func:`robot_rows` where there are robot records."""
    records = [dict(r, file=pathlib.Path(p).stem) for p in paths for r in load_records(p)]
    if not records:
        raise TuningError(f"no records in {[str(p) for p in paths]}")
    if any(r["seed"] < 1000 for r in records):
        raise TuningError("a record has a reported seed (< 1000): tuning runs use seeds 1000 and up")
    robot = robot_rows(records)
    return "\n".join(robust_rows(records)) + ("\n\n" + "\n".join(robot) if robot else "")
