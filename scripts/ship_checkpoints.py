"""Maintainer tool: train and select the behaviour modules shipped in torchrl_rnql/experiments/shipped/.

For each algorithm, trains avoidance and goal-seeking modules for seeds 0..N-1 with the
reproduction's settings (``torchrl_rnql.experiments.protocol.Protocol``), scores every
(avoidance, goal-seeking) pair by combined navigation from the 16 starts of simple, complex and the
maze (goal near and far), and keeps the best pair: most goals reached, then fewest collisions, then
fewest steps. The shipped modules (``rnql-navigate``'s defaults) are therefore *selected*, not
typical; docs/results.md reports the typical ones. The selection is written to
torchrl_rnql/experiments/shipped/selection.json.

    python scripts/ship_checkpoints.py --seeds 8
"""
from __future__ import annotations

import argparse
import itertools
import json
import pathlib

import torch

from torchrl_rnql.experiments.behaviours import AVOIDANCE, GOAL_SEEKING
from torchrl_rnql.experiments.checkpoints import atomic_write_bytes, load_module, shipped_checkpoint
from torchrl_rnql.experiments.config import make_config
from torchrl_rnql.experiments.navigation import navigate_lean
from torchrl_rnql.experiments.protocol import ALGORITHMS, NAV_CASES, NAV_STARTS, Protocol
from torchrl_rnql.experiments.training import train


def score(avoid, goal, max_steps: int):
    """``(goals reached, collisions, steps)`` of a module pair over every navigation case and start."""
    reached = collisions = steps = 0
    for world, goal_name in NAV_CASES:
        for start in NAV_STARTS:
            r, ok = navigate_lean(avoid, goal, world, goal_name, start, max_steps=max_steps)
            reached += ok
            collisions += bool(r.info["collision"])
            steps += r.steps
    return reached, collisions, steps


def _copy(src: pathlib.Path, dst: pathlib.Path) -> None:
    data = src.read_bytes()
    atomic_write_bytes(dst, lambda f: f.write(data))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=8, help="seeds 0..N-1 tried per algorithm and task")
    parser.add_argument("--algos", nargs="+", default=["rnql-pa", "bpql"], choices=sorted(ALGORITHMS))
    parser.add_argument("--work", type=pathlib.Path, default=pathlib.Path("outputs/ship"),
                        help="where the candidate modules are trained (<work>/<algo>/<run_name>.pt)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    torch.set_num_threads(1)
    proto = Protocol()
    shipped = shipped_checkpoint("avoidance").parent
    selection = {}
    for algo in args.algos:
        overrides, label = ALGORITHMS[algo]
        paths = {"avoidance": [], "goal_seeking": []}
        for task, cap, steps in ((AVOIDANCE, proto.success_steps, proto.avoidance_steps),
                                 (GOAL_SEEKING, proto.goal_check_steps, proto.goal_steps)):
            for seed in range(args.seeds):
                cfg = make_config(**overrides, task=task.name, seed=seed, num_hidden=proto.num_hidden,
                                  check_every=proto.check_every, tensorboard=False, progress=False,
                                  success_steps=cap, max_train_steps=steps)
                # one folder per algorithm: rnql and rnql-pa share a run name
                result = train(cfg, args.work / algo, overwrite=True)  # --work is this script's scratch folder
                if result.converged:
                    paths[task.name].append(pathlib.Path(result.checkpoint))
                print(f"{label} {task.name} seed {seed}: converged={result.converged} steps={result.train_steps}",
                      flush=True)
        best = None
        for a_path, g_path in itertools.product(paths["avoidance"], paths["goal_seeking"]):
            reached, collisions, steps = score(load_module(a_path, task="avoidance")[0],
                                               load_module(g_path, task="goal_seeking")[0], proto.nav_steps)
            key = (-reached, collisions, steps)
            if best is None or key < best[0]:
                best = (key, a_path, g_path)
        if best is None:
            print(f"{label}: no converged pair to ship", flush=True)
            continue
        (neg_reached, collisions, steps), a_path, g_path = best
        name = "rnql" if algo.startswith("rnql") else algo
        _copy(a_path, shipped_checkpoint("avoidance", name))
        _copy(g_path, shipped_checkpoint("goal_seeking", name))
        selection[name] = dict(algorithm=label, avoidance=f"{algo}/{a_path.name}", goal_seeking=f"{algo}/{g_path.name}",
                               reached=-neg_reached, of=len(NAV_CASES) * len(NAV_STARTS), collisions=collisions,
                               seeds_tried=args.seeds, converged_avoidance=len(paths["avoidance"]),
                               converged_goal_seeking=len(paths["goal_seeking"]))
        print(f"{label}: shipped {algo}/{a_path.name} + {algo}/{g_path.name}: reached {-neg_reached}/16, "
              f"{collisions} collisions", flush=True)
    text = json.dumps(selection, indent=2) + "\n"
    atomic_write_bytes(shipped / "selection.json", lambda f: f.write(text.encode("utf-8")))
    print(f"wrote {shipped / 'selection.json'}", flush=True)


if __name__ == "__main__":
    main()
