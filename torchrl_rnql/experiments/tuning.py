"""Equal tuning budgets for the compared algorithms, on seeds disjoint from the reported ones.

Every algorithm of the reproduction gets the same budget: :data:`BUDGET_CONFIGS` configurations of
its own key hyperparameters (:data:`SPACES`, a grid each) x the :data:`TUNING_SEEDS`, run with
:func:`~torchrl_rnql.experiments.sweep.run_sweep` (the engine of ``rnql-sweep``) on the avoidance
task with the reproduction's budgets and stop rule. The reported run uses seeds 0-19; the tuning
seeds are 1000 and up, so no reported seed chooses a setting.

A configuration's score is its *success rate* over the tuning seeds: the fraction whose training
met the stop rule and whose frozen greedy policy then reached the step cap from every start of the
training world, with no collision and no stall (:func:`~torchrl_rnql.experiments.sweep.success_table`).
Ties go to the fewer mean training steps (a non-converged seed counts at the cap), then to the
earlier configuration of the grid. The choice is written to ``shipped/tuning.json`` (package data),
which :func:`~torchrl_rnql.experiments.protocol.tuned_overrides` reads::

    python scripts/tune.py --backend local --workers 2          # every algorithm
    python scripts/tune.py --algos bpql --out outputs/tune      # one; an interrupted sweep resumes

See docs/results.md for the chosen configurations and docs/sweeps.md for the sweep engine.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
from typing import Any, Callable, Optional

__all__ = ["BUDGET_CONFIGS", "SPACES", "TUNED_FROM", "TUNING_PATH", "TUNING_SEEDS", "UNTUNED", "choose", "compact_cell", "load_tuning",
           "score_points", "tune", "tuned_overrides"]

TUNING_SEEDS = list(range(1000, 1005))
"""The seeds every configuration is tuned on (disjoint from the reported 0-19)."""
BUDGET_CONFIGS = 24
"""Configurations per algorithm (each on every tuning seed)."""

_RNQL_SPACE = {"num_hidden": [20, 50, 100], "alpha": [0.3, 1.0], "init_samples": [100, 300],
               "temperature_decay": [0.999, 0.9995]}
SPACES: dict[str, dict[str, list[Any]]] = {
    "rnql": _RNQL_SPACE,
    "rnql-pa": _RNQL_SPACE,
    "bpql": {"lr": [0.01, 0.05, 0.1, 0.3], "num_hidden": [20, 50, 100], "temperature_decay": [0.999, 0.9995]},
    "dqn": {"lr": [1e-4, 3e-4, 1e-3, 3e-3], "dqn_cells": [32, 64, 128], "temperature_decay": [0.999, 0.9995]},
}
"""Each algorithm's own key hyperparameters and the values tried (a grid of :data:`BUDGET_CONFIGS` points)."""

TUNED_FROM = {"rnql-pa-original": "rnql-pa", "rnql-pa-noforward": "rnql-pa"}
"""Ablation variants use the configuration tuned for the algorithm they vary (their own overrides win)."""
UNTUNED = {"rnql-robust": "a preset: its values are fixed (docs/robust.md); on the robot tasks it compared 2 "
                          "configurations on the tuning seeds, not this grid of BUDGET_CONFIGS"}
"""Algorithms of the protocol that this study does not tune, and why."""

TUNING_PATH = pathlib.Path(__file__).parent / "shipped" / "tuning.json"
"""Where :func:`tune` writes the choice and :func:`tuned_overrides` reads it."""

SCORE = ("success rate over the tuning seeds (stop rule met from every training start, then every test "
         "run from the training world's four starts at the cap with no collision and no stall); "
         "ties: fewer mean training steps (non-converged at the cap), then the earlier grid point")


def _grid_size(space: dict[str, list]) -> int:
    return math.prod(len(v) for v in space.values())


@functools.lru_cache(maxsize=4)
def _read(path: str, mtime: float) -> dict:
    data = json.loads(pathlib.Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("algos"), dict):
        raise ValueError(f"{path}: not a tuning record (expected a mapping with an 'algos' mapping)")
    return data


def load_tuning(path=TUNING_PATH) -> Optional[dict]:
    """The tuning record at ``path``, or None when there is none."""
    path = pathlib.Path(path)
    if not path.is_file():
        return None
    return _read(str(path), path.stat().st_mtime)


def tuned_overrides(algo: str, path=TUNING_PATH) -> dict:
    """The tuned options of ``algo`` (or of the algorithm its variant varies), ``{}`` when untuned."""
    record = load_tuning(path)
    if record is None:
        return {}
    entry = record["algos"].get(TUNED_FROM.get(algo, algo))
    return dict(entry["chosen"]) if entry else {}


def score_points(records: list[dict], space: dict[str, list], cap: int) -> list[dict]:
    """One row per grid point of ``space`` (in grid order): its success count and mean training steps."""
    import itertools

    from torchrl_rnql.experiments.sweep import _success

    names = sorted(space)
    rows = []
    for values in itertools.product(*(space[n] for n in names)):
        point = dict(zip(names, values))
        mine = [r for r in records if all(r["config"].get(k) == v for k, v in point.items())]
        steps = [r["train_steps"] if r["converged"] else cap for r in mine]
        rows.append(dict(config=point, success=sum(map(_success, mine)), of=len(mine),
                         converged=sum(bool(r["converged"]) for r in mine),
                         mean_train_steps=sum(steps) / len(steps) if steps else math.nan))
    return rows


def choose(rows: list[dict]) -> dict:
    """The best row by :data:`SCORE` (success, then fewer mean training steps, then grid order)."""
    best = min(range(len(rows)), key=lambda i: (-rows[i]["success"] / max(rows[i]["of"], 1),
                                                rows[i]["mean_train_steps"], i))
    return rows[best]


def tune(algos=None, *, out="outputs/tune", backend: str = "local", workers: Optional[int] = None,
         seeds=None, path=TUNING_PATH, cells_path=None, command: str = "", progress: bool = True,
         log: Callable[[str], Any] = print) -> dict:
    """Tune ``algos`` (default: every algorithm of :data:`SPACES`) and write the choice to ``path``.

    Each algorithm's sweep streams to ``<out>/<algo>/results.jsonl`` and resumes from it. Algorithms
    already in ``path`` and not named keep their entry. With ``cells_path``, every cell's compact
    record (:func:`compact_cell`) goes there too, one JSON line each (the raw records of the choice).
    """
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes
    from torchrl_rnql.experiments.protocol import Protocol, _train_config
    from torchrl_rnql.experiments.report.page import environment_record
    from torchrl_rnql.experiments.report.records import git_state
    from torchrl_rnql.experiments.sweep import SweepSpec, run_sweep

    algos = list(algos or SPACES)
    unknown = [a for a in algos if a not in SPACES]
    if unknown:
        raise ValueError(f"no search space for {unknown}; tunable algorithms are {sorted(SPACES)}")
    seeds = list(seeds if seeds is not None else TUNING_SEEDS)
    if set(seeds) & set(range(Protocol().trials)):
        raise ValueError(f"tuning seeds {sorted(set(seeds) & set(range(Protocol().trials)))} are reported seeds")
    proto = Protocol()
    record = load_tuning(path) or {}
    record = dict(record, seeds=seeds, budget={"configs": BUDGET_CONFIGS, "seeds": len(seeds)}, score=SCORE,
                  algos=dict(record.get("algos", {})))
    cells: list[dict] = []
    for algo in algos:
        space = SPACES[algo]
        if _grid_size(space) != BUDGET_CONFIGS:
            raise ValueError(f"{algo}: the grid has {_grid_size(space)} points, the budget is {BUDGET_CONFIGS}")
        base = dataclasses.asdict(_train_config("avoidance", algo, seeds[0], proto, tuned=False))
        for key in ("seed", "progress", "tensorboard", *space):
            base.pop(key)
        log(f"tuning {algo}: {BUDGET_CONFIGS} configurations x {len(seeds)} seeds")
        records = run_sweep(SweepSpec(grid=space, seeds=seeds, base=base), pathlib.Path(out) / algo,
                            backend=backend, workers=workers, progress=progress, log=log)
        cells.extend(compact_cell(algo, r, space) for r in records)
        rows = score_points(records, space, cap=base["max_train_steps"])
        best = choose(rows)
        record["algos"][algo] = dict(space=space, configs_tried=len(rows), points=rows, chosen=best["config"],
                                     chosen_score=best["success"] / max(best["of"], 1))
        log(f"{algo}: chose {best['config']} ({best['success']}/{best['of']} succeeded)")
    commit, dirty = git_state()
    record.update(command=command, commit=commit, dirty=dirty, versions=environment_record())
    path = pathlib.Path(path)
    atomic_write_bytes(path, lambda f: f.write((json.dumps(record, indent=1, sort_keys=True) + "\n").encode()))
    log(f"wrote {path}")
    if cells_path is not None:
        cells_path = pathlib.Path(cells_path)
        kept = [c for c in _read_cells(cells_path) if c["algo"] not in algos]
        lines = "".join(json.dumps(c, sort_keys=True) + "\n" for c in kept + cells)
        atomic_write_bytes(cells_path, lambda f: f.write(lines.encode()))
        log(f"wrote {cells_path} ({len(kept) + len(cells)} cells)")
    return record


def compact_cell(algo: str, record: dict, space: dict) -> dict:
    """A sweep cell's record, compact: its grid point and seed, how training ended, how each test run ended."""
    return dict(algo=algo, seed=record["config"]["seed"], point={k: record["config"][k] for k in sorted(space)},
                converged=bool(record["converged"]), train_steps=record["train_steps"],
                tests={start: t["outcome"] for start, t in (record.get("tests") or {}).items()},
                error=record.get("error", ""))


def _read_cells(path: pathlib.Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.is_file() else []
