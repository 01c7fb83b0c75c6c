"""The robot tasks: avoidance and goal seeking as the protocol's batches of learners, then navigation.

The seeds of one algorithm train as one batch (``train_trial_batch``: the protocol's configuration,
stop rule ``check_starts="all"``, a stall is a failure; sb3-dqn and sb3-ppo one seed at a time); goal seeking is
then tested from the training start and the four test starts. Navigation switches the avoidance and
goal-seeking modules of one algorithm and seed by eq. 9 from every nav_* start of a world.
"""
from __future__ import annotations

import pathlib

from torchrl_rnql.bench.records import record
from torchrl_rnql.bench.tasks import NAV_WORLDS, ROBOT_KINDS

SB3 = ("sb3-dqn", "sb3-ppo")


def robot_protocol(budget: int, success_steps: int):
    from torchrl_rnql.experiments.protocol import Protocol

    return Protocol(avoidance_steps=budget, goal_steps=budget, success_steps=success_steps)


def run_robot(task, algo, seeds, budget, success_steps, modules, robust=None) -> list[dict]:
    """The seeds of ``(task, algo)`` as one batch of learners (the protocol's train_batch units and
    configuration, stop rule check_starts="all"); goal seeking then tests the train and test starts.
    An avoidance record keeps its last check's compact trajectories, ``tracks`` (``{start: [[x, y],
    ...]}``, one point every ``greedy_tests.TRACK_EVERY`` steps); a goal-seeking record its tests' ``stalled``
    and ``tracks`` (a point every ``greedy_tests.SHORT_TRACK_EVERY`` steps), by start."""
    from torchrl_rnql.experiments.protocol import GOAL_TEST_STARTS, evaluate_trial, train_trial_batch

    kind, proto = ROBOT_KINDS[task], robot_protocol(budget, success_steps)
    if algo in SB3:  # one seed at a time (bench.sb3), then tested as the others
        from torchrl_rnql.bench.sb3 import train_sb3

        trials = [train_sb3(kind, s, proto, str(modules), algo=algo) for s in seeds]
    else:
        trials = train_trial_batch(kind, algo, seeds, proto, str(modules),
                                   preset_options=(robust or None) if algo == "rnql-robust" else None)
    walls = [t["train_time_s"] if t["train_time_s"] == t["train_time_s"] else 0.0 for t in trials]
    # the batch's training wall time: its longest learner's (checks excluded, as in each learner's)
    batch = None if algo in SB3 else dict(seeds=[int(s) for s in seeds], wall_s=round(max(walls), 3))
    out = []
    for trial, wall in zip(trials, walls):
        curve = trial["learning_curve"]
        common = dict(wall_s=wall, curve=curve, budget=budget, module=trial["checkpoint"],
                      error=trial.get("error") or None, frames=trial["train_steps"], **({"batch": batch} if batch else {}))
        if algo == "rnql-robust" and robust:
            common["options"] = dict(changed=sorted(robust), **robust)
        if algo in SB3:
            common["options"] = dict(trial["sb3_options"], net_arch=trial["net_arch"], activation="tanh")
        if kind == "avoidance":
            out.append(record(task, algo, trial["seed"], solved=trial["converged"],
                              frames_to_solve=trial["train_steps"] if trial["converged"] else None,
                              final=curve[-1][1] if curve else 0, threshold=success_steps,
                              tracks=trial.get("check_tracks") or {}, **common))
            continue
        tests = evaluate_trial(trial, proto, str(modules))["tests"] if trial["checkpoint"] else {}
        reached = {s: bool(tests.get(s, {}).get("reached", False)) for s in ["train", *GOAL_TEST_STARTS]}
        solved = all(reached.values())
        out.append(record(task, algo, trial["seed"], solved=solved,
                          frames_to_solve=trial["train_steps"] if solved else None,
                          final=sum(reached.values()) / len(reached), threshold=1.0, reached=reached,
                          stalled={s: bool(t.get("stalled")) for s, t in tests.items()},
                          tracks={s: t.get("track", []) for s, t in tests.items()}, **common))
    return out


def run_navigation(task, algo, seed, avoid, goal, modules, nav_steps=2000) -> dict:
    """The avoidance and goal-seeking modules of ``(algo, seed)`` switched by eq. 9 from every nav_* start
    (protocol.navigate_trial's runs, for one world); solved when every start reaches the goal."""
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.navigation import navigate_lean, run_fields
    from torchrl_rnql.experiments.protocol import NAV_STARTS

    runs = []
    if avoid["module"] and goal["module"]:
        a, _ = load_module(pathlib.Path(modules) / avoid["module"], task="avoidance")
        g, _ = load_module(pathlib.Path(modules) / goal["module"], task="goal_seeking")
        for world, goal_name in NAV_WORLDS[task.split(":")[1]]:
            for start in NAV_STARTS:
                r, _ = navigate_lean(a, g, world, goal_name, start, max_steps=nav_steps)
                runs.append(dict(world=world, goal=goal_name or "goal", start=start, **run_fields(r)))
    frames = avoid["frames"] + goal["frames"]
    batch = {}  # both modules trained in batches: the two batches' wall times (the seeds of the avoidance one)
    if avoid.get("batch") and goal.get("batch"):
        batch = dict(batch=dict(seeds=avoid["batch"]["seeds"], wall_s=avoid["batch"]["wall_s"] + goal["batch"]["wall_s"]))
    frac = sum(r["reached"] for r in runs) / len(runs) if runs else 0.0
    return record(task, algo, seed, solved=bool(runs) and frac == 1.0, frames_to_solve=frames if frac == 1.0 else None,
                  final=frac, threshold=1.0, wall_s=avoid["wall_s"] + goal["wall_s"], curve=[(frames, frac)],
                  budget=avoid["budget"] + goal["budget"], runs=runs, frames=frames,
                  error=None if runs else "a module failed to start", **batch)
