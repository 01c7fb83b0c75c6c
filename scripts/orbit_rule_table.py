"""Maintainer tool: the orbit-rule table of docs/experiments.md ("The stop rules") from its records.

Reads ``benchmarks/results/orbit_rule/runs.jsonl``: greedy avoidance runs from the four nav_* starts
of ``simple`` and ``complex``, with no stall or orbit test (a collision or the cap ends them), each
with its track: the position every 50 steps in whole map units, the samples the orbit test of
``StallDetector`` sees. Prints, per policy and world, the runs that outlived the orbit test's first
window (1050 steps) and, over every 1000-step window of those runs, the least radius of gyration
(the rule's statistic), the least net displacement (the multi-window alternative), and the verdict
of the rule (radius of gyration under ``min_spread`` in some window: an orbit).

    python scripts/orbit_rule_table.py [--records benchmarks/results/orbit_rule/runs.jsonl]
    python scripts/orbit_rule_table.py --record OUT.jsonl [--trials RUN_DIR --per-algo 2]   # make them

``--record`` runs the open-loop policies (5,000 steps: they are periodic), the shipped modules and,
with ``--trials``, the converged avoidance trials of a reproduction run directory, the lowest
``--per-algo`` seeds of each algorithm (50,000 steps).
"""
from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from torchrl_rnql.experiments.behaviours import AVOIDANCE, OpenLoop, StallDetector, orbit_spread
from torchrl_rnql.experiments.jsonlines import read_records

OPEN_LOOP = {  # turn sequences (action indices: 0..4 = -30, -15, 0, 15, 30 degrees)
    "spin -30": [0], "spin +30": [4], "circle -15": [1], "circle +15": [3],
    "orbit -15,-15,0,-15,0": [1, 1, 2, 1, 2], "orbit +15,+15,0,+15,0": [3, 3, 2, 3, 2],
    "-15,0": [1, 2], "+15,0": [3, 2], "-15,0,0": [1, 2, 2], "-30,0,0": [0, 2, 2], "+30,0,0": [4, 2, 2],
    "-30,-15,0": [0, 1, 2], "-15,-15,0": [1, 1, 2], "-30,0": [0, 2], "-15,0,0,0": [1, 2, 2, 2],
}
WORLDS = ("simple", "complex")


def _runs(policy, world, steps):
    """The four starts' runs with the sampling of the rule and no stall or orbit test."""
    from torchrl_rnql.experiments.config import make_config

    cfg = make_config(task="avoidance", success_steps=steps)
    untils = [StallDetector(min_displacement=0.0, orbit_window=0) for _ in AVOIDANCE.check_starts()]
    from torchrl_rnql.evaluation import lockstep_rollouts

    ended = lockstep_rollouts(AVOIDANCE.check_env(world, cfg), policy, max_steps=steps,
                              options=[{"start": s} for s in AVOIDANCE.check_starts()], untils=untils)
    return [dict(world=world, start=s, steps=r.steps, ending=r.outcome, sample_every=50, track=r.track)
            for s, r in zip(AVOIDANCE.check_starts(), ended)]


def record(out: pathlib.Path, trials=None, per_algo: int = 2) -> None:
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.checkpoints import load_module, shipped_checkpoint

    rows = [dict(policy=name, kind="open loop", **r) for name, turns in OPEN_LOOP.items() for w in WORLDS
            for r in _runs(OpenLoop(turns), w, 5_000)]
    modules = [(f"shipped {a}", "shipped", shipped_checkpoint("avoidance", a)) for a in ("rnql", "bpql")]
    if trials:
        taken: dict = {}
        for t in sorted(read_records(pathlib.Path(trials) / "trials.jsonl"), key=lambda t: (t["algo"], t["seed"])):
            if t["kind"] == "avoidance" and t["converged"] and taken.setdefault(t["algo"], 0) < per_algo:
                taken[t["algo"]] += 1
                modules.append((f"{t['algo']} seed {t['seed']}", "converged trial", pathlib.Path(trials) / t["checkpoint"]))
    for name, kind, path in modules:
        net, _ = load_module(path, task="avoidance")
        rows += [dict(policy=name, kind=kind, **r) for w in WORLDS for r in _runs(GreedyQPolicy(net), w, 50_000)]
    from rnql_envs import atomic_write

    atomic_write(out, "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows).encode())


def _window_stats(track, n):
    """(least radius of gyration, least net displacement) over the windows of ``n + 1`` samples."""
    if len(track) <= n:
        return None
    rg = min(orbit_spread(track[i:i + n + 1]) for i in range(len(track) - n))
    d = min(float(np.hypot(*np.subtract(track[i + n], track[i]))) for i in range(len(track) - n))
    return rg, d


def table(path: pathlib.Path) -> None:
    rule = StallDetector()
    n = rule.orbit_window // rule.sample_every
    groups: dict = {}
    for r in read_records(path):
        groups.setdefault((r["kind"], r["policy"], r["world"]), []).append(r)
    print(f"| kind | policy | world | runs past {rule.orbit_window + rule.sample_every} steps | least radius of "
          f"gyration, {rule.orbit_window}-step windows | least net displacement, {rule.orbit_window}-step windows | "
          f"orbit (< {rule.min_spread:g}) |")
    print("|---|---|---|---|---|---|---|")
    for (kind, policy, world), runs in groups.items():
        stats = [s for s in (_window_stats(r["track"], n) for r in runs) if s is not None]
        if not stats:
            print(f"| {kind} | {policy} | {world} | 0 of {len(runs)} | - | - | - |")
            continue
        rg, d = min(s[0] for s in stats), min(s[1] for s in stats)
        orbits = sum(s[0] < rule.min_spread for s in stats)
        print(f"| {kind} | {policy} | {world} | {len(stats)} of {len(runs)} | {rg:.1f} | {d:.1f} | "
              f"{orbits} of {len(stats)} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=pathlib.Path, default=pathlib.Path("benchmarks/results/orbit_rule/runs.jsonl"))
    parser.add_argument("--record", type=pathlib.Path, default=None, help="make the records into this file")
    parser.add_argument("--trials", type=pathlib.Path, default=None, help="a reproduction run directory (--record)")
    parser.add_argument("--per-algo", type=int, default=2, help="converged trials per algorithm, lowest seeds (--record)")
    args = parser.parse_args(argv)
    if args.record:
        import torch

        torch.set_num_threads(1)
        record(args.record, args.trials, args.per_algo)
        return 0
    table(args.records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
