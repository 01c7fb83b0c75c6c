"""Tuning the reactive navigators (:mod:`torchrl_rnql.bench.reactive`) with one fixed budget for both.

Each controller gets the configurations of :data:`GRIDS` (12 each), scored by the success rate on the
tuning worlds only (:func:`tuning_worlds`: the first :data:`TUNING_PER_LEVEL` worlds of each level of
the benchmark's ``tuning`` set, :mod:`torchrl_rnql.bench.worlds`, from each of their planner-proven
pairs; the reported worlds are never run here). A success is the goal reached without a collision within
:data:`MAX_STEPS` steps; a stall (:class:`~torchrl_rnql.experiments.behaviours.StallDetector`: under 20
units of net motion in 100 steps) ends the run as a failure.
:func:`choose` takes the most successes, then the fewer mean steps over the successes, then the earlier
grid point; :data:`~torchrl_rnql.bench.reactive.DEFAULTS` holds its choice.

    python -m torchrl_rnql.bench.reactive_tuning                 # tune, write the records, print the table
    python -m torchrl_rnql.bench.reactive_tuning --hand_built    # the defaults on the four shipped worlds

The records (``benchmarks/results/reactive_tuning.jsonl``): a header line (worlds, caps, the commit),
then one line per configuration with its outcome on each pair, in the header's order, as one letter:
``r`` reached, ``c`` collision, ``s`` stall, ``t`` the step cap.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import gymnasium as gym

import rnql_envs  # registers the RNQL/* ids
from torchrl_rnql.bench.reactive import DEFAULTS, ReactiveError, make_controller
from torchrl_rnql.evaluation import greedy_rollout
from torchrl_rnql.experiments.behaviours import StallDetector

__all__ = ["GRIDS", "HAND_BUILT", "MAX_STEPS", "choose", "run_controller", "run_policy", "score", "tune_reactive",
           "tuning_worlds"]

MAX_STEPS = 2000
RECORDS = pathlib.Path("benchmarks", "results", "reactive_tuning.jsonl")
TUNING_PER_LEVEL = 10
"""tuning worlds per level (the first of the benchmark's ``tuning`` set)"""
HAND_BUILT = tuple((world, goal, f"nav_{i}") for world, goal in
                   (("simple", "goal"), ("complex", "goal"), ("maze", "near"), ("maze", "far")) for i in range(1, 5))
"""The shipped worlds' navigation runs: ``(world, goal, start)``."""
GRIDS = {
    "potential_field": {f"k{k}_d{d:g}": {"repulsion": k, "influence": d}
                        for k in (0.01, 0.03, 0.1, 0.3) for d in (15.0, 25.0, 40.0)},
    "bug": {f"f{f:g}_b{b:g}_{side}": {"follow_distance": f, "block_distance": b, "leave_margin": 5.0, "side": side}
            for f in (10.0, 15.0, 20.0) for b in (10.0, 18.0) for side in ("near", "right")},
}
"""``GRIDS[controller][config]``: the parameters of each configuration (the same count for both)."""
_LETTER = {"reached": "r", "collision": "c", "stall": "s", "cap": "t"}


def tuning_worlds(limit: int = TUNING_PER_LEVEL) -> list[tuple[str, rnql_envs.World, str, str]]:
    """``(label, world, start, goal)`` for each pair of the first ``limit`` tuning worlds of each level,
    labels ``"<world name>/<start>"`` (``"dense-3/start_1"``)."""
    from torchrl_rnql.bench.worlds import world_set

    return [(f"{bw.name}/{p.start}", bw.world, p.start, p.goal) for bw in world_set("tuning", limit=limit)
            for p in bw.pairs]


def run_policy(make_policy, world, start: str, goal: str, *, max_steps: int = MAX_STEPS) -> dict:
    """One greedy run of ``make_policy(env)``: ``{"outcome", "steps"}``, the outcome that of
    :attr:`~torchrl_rnql.evaluation.Rollout.outcome`: reached, collision, stall (the :class:`StallDetector`
    fired) or cap."""
    env = gym.make("RNQL/Navigation-v0", world=world, start=start, goal=goal).unwrapped
    policy = make_policy(env)
    if hasattr(policy, "reset"):
        policy.reset()
    rollout = greedy_rollout(env, policy, max_steps=max_steps, until=StallDetector())
    return {"outcome": rollout.outcome, "steps": rollout.steps}


def run_controller(name: str, params: dict, world, start: str, goal: str, *, max_steps: int = MAX_STEPS) -> dict:
    """:func:`run_policy` of the reactive controller ``name`` with ``params``."""
    return run_policy(lambda env: make_controller(name, env, **params), world, start, goal, max_steps=max_steps)


def score(name: str, params: dict, cases, *, max_steps: int = MAX_STEPS, make_policy=None) -> dict:
    """The runs of one configuration over ``cases`` (``(world, start, goal)``): ``{"success", "runs",
    "outcomes", "mean_steps"}``, ``mean_steps`` over the successes (None without one). ``make_policy``
    (``env -> policy``) replaces the reactive controller ``name`` (the switch's tuning)."""
    if make_policy is None:
        runs = [run_controller(name, params, world, start, goal, max_steps=max_steps) for world, start, goal in cases]
    else:
        runs = [run_policy(make_policy, world, start, goal, max_steps=max_steps) for world, start, goal in cases]
    reached = [r["steps"] for r in runs if r["outcome"] == "reached"]
    return {"success": len(reached), "runs": len(runs), "outcomes": "".join(_LETTER[r["outcome"]] for r in runs),
            "mean_steps": sum(reached) / len(reached) if reached else None}


def tune_reactive(worlds, grid=GRIDS, *, max_steps: int = MAX_STEPS) -> list[dict]:
    """Score every configuration of ``grid`` (``{controller: {config: params}}``) on ``worlds``
    (``(label, World, start, goal)``, :func:`tuning_worlds`): one record per configuration, in grid order."""
    counts = {name: len(configs) for name, configs in grid.items()}
    if len(set(counts.values())) > 1:
        raise ReactiveError(f"every controller must get the same number of configurations, got {counts}")
    cases = [(world, start, goal) for _, world, start, goal in worlds]
    records = []
    for name, configs in grid.items():
        for config, params in configs.items():
            started = time.perf_counter()
            result = score(name, params, cases, max_steps=max_steps)
            records.append({"controller": name, "config": config, "params": params, **result,
                            "wall_s": round(time.perf_counter() - started, 2)})
    return records


def choose(records: list[dict]) -> dict:
    """``{controller: record}``: the most successes, then the fewer mean steps, then the earlier record."""
    best: dict[str, dict] = {}
    for record in records:
        key = (-record["success"], record["mean_steps"] if record["mean_steps"] is not None else float("inf"))
        held = best.get(record["controller"])
        if held is None or key < (-held["success"], held["mean_steps"] if held["mean_steps"] is not None else float("inf")):
            best[record["controller"]] = record
    return best


def read_tuning(path=RECORDS) -> tuple[dict, list[dict]]:
    """``(header, records)`` of a tuning file."""
    from torchrl_rnql.experiments.jsonlines import read_records

    lines = read_records(path)
    if not lines or lines[0].get("kind") != "header":
        raise ReactiveError(f"{path}: not a reactive tuning file (no header line)")
    return lines[0], [line for line in lines[1:] if line.get("kind") != "header"]  # later runs add their headers


def _table(records, labels) -> str:
    families = list(dict.fromkeys(label.split("-")[0] for label in labels))
    rows = [f"| controller | config | success | {' | '.join(families)} | mean steps |", "|---" * (4 + len(families)) + "|"]
    for r in records:
        per = [sum(o == "r" for o, lab in zip(r["outcomes"], labels) if lab.startswith(fam + "-")) for fam in families]
        steps = "-" if r["mean_steps"] is None else f"{r['mean_steps']:.0f}"
        rows.append(f"| {r['controller']} | {r['config']} | {r['success']}/{r['runs']} | {' | '.join(map(str, per))} | {steps} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchrl_rnql.bench.reactive_tuning", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=RECORDS, help="the records file (rewritten whole)")
    parser.add_argument("--hand_built", action="store_true", help="score DEFAULTS on the shipped worlds instead")
    args = parser.parse_args(argv)
    if args.hand_built:
        for name, params in DEFAULTS.items():
            result = score(name, params, [(w, s, g) for w, g, s in HAND_BUILT])
            steps = "-" if result["mean_steps"] is None else f"{result['mean_steps']:.0f}"
            print(f"{name}: {result['success']}/{result['runs']} reached (mean steps {steps}); by run "
                  + ", ".join(f"{w}/{g}/{s}={o}" for (w, g, s), o in zip(HAND_BUILT, result["outcomes"])))
        return 0
    from torchrl_rnql.bench.records import meta

    worlds = tuning_worlds()
    started = time.perf_counter()
    records = tune_reactive(worlds)
    header = {"kind": "header", "worlds": [w[0] for w in worlds], "set": "tuning", "per_level": TUNING_PER_LEVEL,
              "max_steps": MAX_STEPS, "stall": {"window": 100, "min_displacement": 20.0},
              "wall_s": round(time.perf_counter() - started, 1),
              **meta(argv), "command": " ".join(["python -m torchrl_rnql.bench.reactive_tuning", *(sys.argv[1:] if argv is None else argv)])}
    rnql_envs.atomic_write(args.out, "".join(json.dumps(line) + "\n" for line in [header, *records]).encode())
    print(_table(records, header["worlds"]))
    for name, record in choose(records).items():
        print(f"chosen {name}: {record['config']} {record['params']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
