"""Every tuning run the suite's algorithms had, counted from the committed tuning records (docs/benchmarks.md,
"Tuning budgets, counted"): per task and algorithm, the configurations tried, the runs (configuration x
seed), the seeds and the objective, with the record files they come from. Nothing is typed in by hand:
a run that has no record counts in no budget.

The sources (paths relative to the repository root; a missing one is skipped):

- ``benchmarks/results/gym_tune/<task>__<algo>__<config>.jsonl``: the v1 grid of rnql, bpql and dqn
  (``rnql-bench tune``; objective: most solved at the first solve, then fewest frames);
- ``benchmarks/results/robust_tune_round{1,2}.jsonl``, ``benchmarks/results/robust_tune/*.jsonl``: the
  robust preset's rounds (docs/robust.md; v1 objective);
- ``benchmarks/results/{input_scale,stays_solved,acrobot_v2,mountaincar_v2}/*.jsonl``: the preset's suite v2
  studies on the tuning seeds (objective: solved by the held-out final score; ``scripts/v2_table.py``); a
  record copied into a second study (its baseline, from ``v2_first_look/``) counts once (``v2_first_look/``
  itself holds first looks, not tuning: the wall-alone look of every algorithm on CartPole-v1);
- ``docs/results/tuning_cells.jsonl``: the reproduction's tuning of rnql (shared and per-action P), bpql
  and dqn on avoidance, 24 configurations x 5 seeds (docs/experiments.md, "Tuning").
"""
from __future__ import annotations

import json
import pathlib

from torchrl_rnql.experiments.jsonlines import read_records

__all__ = ["count", "table"]

V1, V2, REPRO = "v1: first solve", "v2: final score", "reproduction: stop rule + tests"
V2_STUDIES = ("input_scale", "stays_solved", "acrobot_v2", "mountaincar_v2")
"""The folders of ``benchmarks/results`` that hold suite v2 runs on the tuning seeds (``scripts/v2_table.py``)."""


def _rows(root: pathlib.Path):
    """``(task, algo, config, seed, objective, source)`` of every tuning run on record."""
    res = root / "benchmarks" / "results"
    for path in sorted((res / "gym_tune").glob("*__*__*.jsonl")):
        config = path.stem.split("__", 2)[2]
        for r in read_records(path):
            yield r["task"], r["algo"], config, r["seed"], V1, "gym_tune/"
    for path in [res / "robust_tune_round1.jsonl", res / "robust_tune_round2.jsonl"]:
        for r in read_records(path) if path.exists() else []:
            yield r["env"], "rnql-robust", f"{path.stem}:{r['config']}", r["seed"], V1, path.name
    for path in sorted((res / "robust_tune").glob("*.jsonl")):
        for r in read_records(path):
            yield r["task"], r["algo"], path.stem, r["seed"], V1, "robust_tune/"
    seen = set()  # a record copied into a second study (a study's baseline) is one run
    for study in V2_STUDIES:
        for path in sorted((res / study).glob("*.jsonl")):
            for r in read_records(path):
                run = json.dumps(r, sort_keys=True)
                if run not in seen:
                    seen.add(run)
                    yield r["task"], r["algo"], f"{study}:{path.stem}", r["seed"], V2, f"{study}/"
    cells = root / "docs" / "results" / "tuning_cells.jsonl"
    for r in read_records(cells) if cells.exists() else []:
        algo = "rnql" if r["algo"].startswith("rnql") else r["algo"]  # rnql-pa: rnql's per-action P, in its space
        yield ("RNQL/Avoidance-v0", algo, f"{r['algo']}:{json.dumps(r['point'], sort_keys=True)}", r["seed"], REPRO,
               "docs/results/tuning_cells.jsonl")


def count(root=".") -> dict:
    """``{(task, algo): dict(configs, runs, seeds, objectives, sources)}`` over every tuning run on record."""
    out: dict = {}
    for task, algo, config, seed, objective, source in _rows(pathlib.Path(root)):
        cell = out.setdefault((task, algo), dict(configs=set(), runs=0, seeds=set(), objectives=set(), sources=set()))
        cell["configs"].add(config)
        cell["runs"] += 1
        cell["seeds"].add(int(seed))
        cell["objectives"].add(objective)
        cell["sources"].add(source)
    return out


def table(root=".", algos=("rnql-robust", "rnql", "bpql", "dqn", "sb3-dqn", "sb3-ppo"), tasks=None) -> str:
    """Markdown: one row per task and algorithm of ``algos`` (a pair with no tuning run says so)."""
    from torchrl_rnql.bench.tasks import GYM_TASKS, ROBOT_KINDS

    cells = count(root)
    tasks = tasks or (*GYM_TASKS, *ROBOT_KINDS)
    lines = ["| task | algorithm | configurations | runs (configuration x seed) | seeds | objective | records |",
             "|---|---|---|---|---|---|---|"]
    for task in tasks:
        for algo in algos:
            c = cells.get((task, algo))
            if c is None:
                why = "the zoo's settings, as published" if algo.startswith("sb3") and task in GYM_TASKS else \
                    "borrowed, untuned (docs/unknown_worlds.md, \"Equal tuning\")" if algo.startswith("sb3") else "none"
                lines.append(f"| {task} | {algo} | 0 | 0 | - | {why} | - |")
                continue
            seeds = sorted(c["seeds"])
            lines.append(f"| {task} | {algo} | {len(c['configs'])} | {c['runs']} | {seeds[0]}-{seeds[-1]} | "
                         f"{'; '.join(sorted(c['objectives']))} | {', '.join(f'`{s}`' for s in sorted(c['sources']))} |")
    return "\n".join(lines)
