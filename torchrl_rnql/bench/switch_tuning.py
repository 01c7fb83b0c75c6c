"""Tuning the learned navigators for navigation: the switch's safe distance ``d_s`` (eq. 9), with the budget
of each reactive controller (docs/unknown_worlds.md, "Equal tuning").

Each algorithm's modules, trained on the tuning seeds :data:`TUNING_SEEDS` (never reported), are switched at
each of the 12 safe distances of :data:`SAFE_DISTANCES` (the count of each reactive controller's grid,
:data:`~torchrl_rnql.bench.reactive_tuning.GRIDS`) on the same tuning pairs
(:func:`~torchrl_rnql.bench.reactive_tuning.tuning_worlds`), scored the same way (the goal reached without a
collision or a stall within 2000 steps) and chosen by the same rule
(:func:`~torchrl_rnql.bench.reactive_tuning.choose`: the most successes over the seeds, then the fewer mean
steps, then the earlier grid point). The records (``benchmarks/results/worlds/switch_tuning.jsonl``) hold,
for each tuning run, a header, then one line per (algorithm, safe distance) with each seed's outcomes.
"""
from __future__ import annotations

import json
import pathlib
import time

from torchrl_rnql.bench.protocol_v2 import TUNING_SEEDS as PROTOCOL_TUNING_SEEDS

__all__ = ["SAFE_DISTANCES", "TUNING_SEEDS", "chosen", "tune_switch"]

SAFE_DISTANCES = (6.0, 8.0, 10.0, 12.0, 14.0, 15.0, 16.0, 18.0, 20.0, 22.0, 25.0, 30.0)
"""The grid: 12 values around the paper's 15 map units (the sensor range is 40)."""
TUNING_SEEDS = PROTOCOL_TUNING_SEEDS[:3]
"""the first three of suite v2's tuning seeds (1000-1002)"""


def tune_switch(units_of, algos, seeds=TUNING_SEEDS, grid=SAFE_DISTANCES, *, limit=None) -> list[dict]:
    """One record per ``(algo, d_s)``: ``units_of(algo, seeds)`` gives the learned units (world_bench's), each
    unit's modules switched at ``d_s`` on every tuning pair."""
    from torchrl_rnql.bench import reactive_tuning as rt
    from torchrl_rnql.bench.world_runs import learned_controller
    from torchrl_rnql.experiments.navigation import load_behaviours

    worlds = rt.tuning_worlds() if limit is None else rt.tuning_worlds(limit)
    cases = [(world, start, goal) for _, world, start, goal in worlds]
    records = []
    for algo in algos:
        units = units_of(algo, seeds)
        modules = [load_behaviours(*u["paths"]) if u["paths"] else None for u in units]
        for d_s in grid:
            started = time.perf_counter()
            per_seed = []
            for unit, mods in zip(units, modules):
                if mods is None:  # no module: every run fails
                    per_seed.append(dict(seed=unit["seed"], success=0, outcomes="n" * len(cases), mean_steps=None))
                    continue
                r = rt.score(algo, {}, cases, make_policy=learned_controller(*mods, safe_distance=d_s))
                per_seed.append(dict(seed=unit["seed"], **{k: r[k] for k in ("success", "outcomes", "mean_steps")}))
            steps = [p["mean_steps"] for p in per_seed if p["mean_steps"] is not None]
            records.append(dict(controller=algo, config=f"ds{d_s:g}", params=dict(safe_distance=d_s),
                                success=sum(p["success"] for p in per_seed), runs=len(cases) * len(units),
                                mean_steps=sum(steps) / len(steps) if steps else None, seeds=per_seed,
                                wall_s=round(time.perf_counter() - started, 2)))
    return records


def write(path, records, header) -> None:
    """Write ``records`` to the tuning file ``path`` atomically, after the lines of every algorithm this run
    did not tune (a later tuning run adds its header and records; it never drops another algorithm's)."""
    from rnql_envs import atomic_write
    from torchrl_rnql.bench.records import BenchError
    from torchrl_rnql.experiments.jsonlines import read_records

    kept = []
    if pathlib.Path(path).is_file():
        lines = read_records(path)
        if lines and lines[0].get("worlds") != header["worlds"]:
            raise BenchError(f"{path}: tuned on other worlds than this run's; write to another file")
        tuned = {r["controller"] for r in records}
        kept = [line for line in lines if line.get("kind") == "header" or line.get("controller") not in tuned]
    lines = [*kept, dict(kind="header", **header), *records]
    atomic_write(path, "".join(json.dumps(line) + "\n" for line in lines).encode())


def chosen(path) -> dict:
    """``{algo: d_s}``: the choice of the tuning records at ``path``."""
    from torchrl_rnql.bench.reactive_tuning import choose, read_tuning

    _, records = read_tuning(path)
    return {algo: r["params"]["safe_distance"] for algo, r in choose(records).items()}
