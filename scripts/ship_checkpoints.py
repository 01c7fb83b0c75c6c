"""Train and select the behaviour modules shipped in checkpoints/shipped/ (used by navigate.py).

For each algorithm, trains avoidance and goal-seeking modules for seeds 0..N-1 with the
reproduction's settings, scores every (avoidance, goal-seeking) pair by combined navigation from the
16 starts of simple, complex and the maze (goal near and far), and keeps the best pair: most goals
reached, then fewest collisions, then fewest steps. The shipped modules are therefore *selected*, not
typical; docs/results.md reports the typical ones. The selection is written to
checkpoints/shipped/selection.json.

    python scripts/ship_checkpoints.py --seeds 8
"""
from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import shutil
import sys

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import torch  # noqa: E402

import rnql_envs  # noqa: E402,F401
from navigate import navigate_lean  # noqa: E402
from reproduce import ALGORITHMS, NAV_CASES, NAV_STARTS, Protocol  # noqa: E402
from train_avoidance import AVOIDANCE  # noqa: E402
from train_behaviour import load_module, make_config, train  # noqa: E402
from train_goal_seeking import GOAL_SEEKING  # noqa: E402

SHIPPED = HERE.parent / "checkpoints" / "shipped"


def score(avoid, goal, max_steps: int):
    reached = collisions = steps = 0
    for world, goal_name in NAV_CASES:
        for start in NAV_STARTS:
            r, ok = navigate_lean(avoid, goal, world, goal_name, start, max_steps=max_steps)
            reached += ok
            collisions += bool(r.info["collision"])
            steps += r.steps
    return reached, collisions, steps


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--algos", nargs="+", default=["rnql-pa", "bpql"], choices=sorted(ALGORITHMS))
    parser.add_argument("--work", type=pathlib.Path, default=HERE.parent / "outputs" / "ship")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    proto = Protocol()
    SHIPPED.mkdir(parents=True, exist_ok=True)
    selection = {}
    for algo in args.algos:
        overrides, label = ALGORITHMS[algo]
        paths = {"avoidance": [], "goal_seeking": []}
        for task, cap, steps in ((AVOIDANCE, proto.success_steps, proto.avoidance_steps),
                                 (GOAL_SEEKING, proto.goal_check_steps, proto.goal_steps)):
            for seed in range(args.seeds):
                path = args.work / f"{task.name}_{algo}_seed{seed}.pt"
                cfg = make_config(**overrides, seed=seed, num_hidden=proto.num_hidden, logdir="", progress=False,
                                  checkpoint=str(path), success_steps=cap, max_train_steps=steps)
                result = train(cfg, task)
                if result.converged:
                    paths[task.name].append(path)
                print(f"{label} {task.name} seed {seed}: converged={result.converged} steps={result.train_steps}",
                      flush=True)
        best = None
        for a_path, g_path in itertools.product(paths["avoidance"], paths["goal_seeking"]):
            reached, collisions, steps = score(load_module(a_path)[0], load_module(g_path)[0], proto.nav_steps)
            key = (-reached, collisions, steps)
            if best is None or key < best[0]:
                best = (key, a_path, g_path)
        if best is None:
            print(f"{label}: no converged pair to ship", flush=True)
            continue
        (neg_reached, collisions, steps), a_path, g_path = best
        name = "rnql" if algo.startswith("rnql") else algo
        shutil.copy(a_path, SHIPPED / f"avoidance_{name}.pt")
        shutil.copy(g_path, SHIPPED / f"goal_seeking_{name}.pt")
        selection[name] = dict(algorithm=label, avoidance=a_path.name, goal_seeking=g_path.name,
                               reached=-neg_reached, of=len(NAV_CASES) * len(NAV_STARTS), collisions=collisions,
                               seeds_tried=args.seeds, converged_avoidance=len(paths["avoidance"]),
                               converged_goal_seeking=len(paths["goal_seeking"]))
        print(f"{label}: shipped {a_path.name} + {g_path.name}: reached {-neg_reached}/16, {collisions} collisions",
              flush=True)
    (SHIPPED / "selection.json").write_text(json.dumps(selection, indent=2) + "\n")


if __name__ == "__main__":
    main()
