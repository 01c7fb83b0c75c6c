"""The paper's evaluation protocol: which algorithms, which worlds and starts, and one trial of each.

Yang, Shi & Rong (2016), Tables 2-5 and the combined navigation (Figs. 13-17), for:

* ``rnql``     - RNQL as the paper states it: OS-ELM with one covariance P (LSQI start, eq. 13);
* ``rnql-pa``  - RNQL with one P per action (our working variant; see docs/experiments.md);
* ``rnql-pa-original`` - the same with the original OS-ELM start (Table 3's ablation);
* ``bpql``     - the backpropagation baseline.

A trial trains one behaviour module through TorchRL (:func:`~torchrl_rnql.experiments.training.train`),
then tests the frozen greedy policy on the lean numpy path. :func:`run_all_trials` runs the trials in
spawned worker processes; :func:`navigate_all` switches each trial's two modules by eq. 9.

Trial records are plain data (JSON lines in ``trials.jsonl``); a record's ``checkpoint`` is relative
to the run directory, so that a run directory can be moved and re-rendered (``--from-trials``).
"""
from __future__ import annotations

import concurrent.futures as futures
import dataclasses
import json
import math
import multiprocessing as mp
import pathlib
from typing import IO, Optional

__all__ = ["ALGORITHMS", "AVOIDANCE_ALGOS", "AVOIDANCE_TEST_WORLDS", "GOAL_ALGOS", "GOAL_TEST_STARTS",
           "NAV_ALGOS", "NAV_CASES", "NAV_STARTS", "QUICK", "Protocol", "checkpoint_path", "navigate_all",
           "run_all_trials", "run_trial"]

ALGORITHMS = {
    # name: (TrainConfig overrides, label)
    "rnql": (dict(algo="rnql", init="lsqi", covariance="shared"), "RNQL (shared P, as in the paper)"),
    "rnql-pa": (dict(algo="rnql", init="lsqi", covariance="per_action"), "RNQL (per-action P)"),
    "rnql-pa-original": (dict(algo="rnql", init="original", covariance="per_action"),
                         "RNQL (per-action P, original OS-ELM start)"),
    "bpql": (dict(algo="bpql"), "BPQL"),
}
"""The compared algorithms: their :class:`~torchrl_rnql.experiments.config.TrainConfig` overrides and labels."""
AVOIDANCE_ALGOS = ["rnql", "rnql-pa", "rnql-pa-original", "bpql"]
GOAL_ALGOS = ["rnql", "rnql-pa", "bpql"]
NAV_ALGOS = ["rnql-pa", "bpql", "rnql"]
AVOIDANCE_TEST_WORLDS = ["simple", "complex", "maze"]
GOAL_TEST_STARTS = ["test_1", "test_2", "test_3", "test_4"]
NAV_CASES = [("simple", None), ("complex", None), ("maze", "near"), ("maze", "far")]
NAV_STARTS = ["nav_1", "nav_2", "nav_3", "nav_4"]


@dataclasses.dataclass
class Protocol:
    """The budgets of a reproduction run (the full run's defaults; :data:`QUICK` for a smoke test)."""

    trials: int = 20
    avoidance_steps: int = 15_000      # training cap (learning steps)
    goal_steps: int = 5_000
    success_steps: int = 50_000        # the paper's 50,000 s of collision-free motion
    goal_check_steps: int = 1_000      # a goal-seeking greedy run's cap
    nav_steps: int = 2_000
    check_every: int = 250
    num_hidden: int = 50


QUICK = Protocol(trials=2, avoidance_steps=1_500, goal_steps=1_000, success_steps=2_000, goal_check_steps=500,
                 nav_steps=500)
"""A couple of minutes: few trials and small caps (``rnql-reproduce --quick``)."""


def checkpoint_path(record: dict, root) -> pathlib.Path:
    """The module file of a trial record; a relative ``checkpoint`` is relative to the run directory ``root``."""
    return pathlib.Path(root) / record["checkpoint"]


# ------------------------------------------------------------------------------------------ trials
def run_trial(kind: str, algo: str, seed: int, proto: Protocol, root: str) -> dict:
    """One trial (in a worker process): train one module, then test it greedily. Returns plain data.

    The module is written to ``<root>/checkpoints/<algo>/<run_name>.pt``; the record's ``checkpoint``
    is that path relative to ``root``.
    """
    import torch

    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.behaviours import TASKS, make_check_env
    from torchrl_rnql.experiments.config import make_config
    from torchrl_rnql.experiments.training import train

    torch.set_num_threads(1)
    overrides, _ = ALGORITHMS[algo]
    task = TASKS[kind]
    cfg = make_config(
        **overrides, task=kind, seed=seed, num_hidden=proto.num_hidden, check_every=proto.check_every,
        tensorboard=False, progress=False,
        max_train_steps=proto.avoidance_steps if kind == "avoidance" else proto.goal_steps,
        success_steps=proto.success_steps if kind == "avoidance" else proto.goal_check_steps,
    )
    root_dir = pathlib.Path(root)
    # rnql and rnql-pa share a run name (they differ in the covariance only): one folder per algorithm.
    rel_dir = pathlib.Path("checkpoints") / algo
    base = dict(kind=kind, algo=algo, seed=seed)
    try:
        result = train(cfg, root_dir / rel_dir)
    except ValueError as err:
        # Two ways the original OS-ELM start fails, both reported as such: an initial chunk of
        # deficient rank has no (H0^T H0)^-1 (LSQI needs none), and an ill-conditioned one gives a P0
        # so large that a later rank-1 update would leave P indefinite (the math core refuses it).
        message = str(err)
        if "singular" in message:
            failure = "init"
        elif "numerically unsafe" in message:
            failure = "numerical"
        else:
            raise
        return dict(base, converged=False, init_failed=failure == "init", failure=failure, error=message,
                    train_steps=0, train_time_s=math.nan, check_time_s=0.0, collisions=0, lsqi_lambda=math.nan,
                    checkpoint="", tests={})

    policy = GreedyQPolicy(result.net)
    tests = {}
    if kind == "avoidance":
        for world in AVOIDANCE_TEST_WORLDS:
            for start in NAV_STARTS:
                r = task.greedy(make_check_env(task, world, start=start), policy, proto.success_steps)
                tests[f"{world}/{start}"] = dict(steps=r.steps, collision=bool(r.info["collision"]))
    else:
        for start in ["train", *GOAL_TEST_STARTS]:
            r = task.greedy(make_check_env(task, "open", start=start), policy, proto.goal_check_steps)
            tests[start] = dict(steps=r.steps, reached=task.succeeded(r, cfg))
    return dict(base, init_failed=False, failure="", converged=result.converged, train_steps=result.train_steps,
                train_time_s=result.train_time_s, check_time_s=result.check_time_s, collisions=result.collisions,
                lsqi_lambda=result.lsqi_lambda, checkpoint=str(rel_dir / f"{cfg.run_name}.pt"), tests=tests)


def _key(record: dict):
    return record["kind"], record["algo"], record["seed"]


def run_all_trials(proto: Protocol, root, workers: int, records: Optional[IO[str]] = None,
                   progress: bool = True) -> list[dict]:
    """Every trial of the protocol in ``workers`` spawned processes; the records, sorted.

    Each record is also written to ``records`` (a text file) as one JSON line as soon as its trial ends.
    """
    from tqdm.auto import tqdm

    jobs = [("avoidance", a, s) for a in AVOIDANCE_ALGOS for s in range(proto.trials)]
    jobs += [("goal_seeking", a, s) for a in GOAL_ALGOS for s in range(proto.trials)]
    results = []
    ctx = mp.get_context("spawn")
    with futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending = {pool.submit(run_trial, k, a, s, proto, str(root)): (k, a, s) for k, a, s in jobs}
        with tqdm(total=len(pending), desc="trials", disable=not progress) as bar:
            for done in futures.as_completed(pending):
                res = done.result()
                results.append(res)
                if records is not None:
                    records.write(json.dumps(res) + "\n")
                    records.flush()
                bar.update(1)
    return sorted(results, key=_key)


# ------------------------------------------------------------------------------- combined navigation
def navigate_all(results: list[dict], proto: Protocol, root) -> list[dict]:
    """Trial i's avoidance and goal-seeking modules, switched by eq. 9, from every start (numpy path)."""
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.navigation import navigate_lean

    by = {_key(r): r for r in results}
    rows = []
    for algo in NAV_ALGOS:
        for seed in range(proto.trials):
            avoid, _ = load_module(checkpoint_path(by[("avoidance", algo, seed)], root), task="avoidance")
            goal, _ = load_module(checkpoint_path(by[("goal_seeking", algo, seed)], root), task="goal_seeking")
            for world, goal_name in NAV_CASES:
                for start in NAV_STARTS:
                    r, reached = navigate_lean(avoid, goal, world, goal_name, start, max_steps=proto.nav_steps)
                    rows.append(dict(algo=algo, seed=seed, world=world, goal=goal_name or "goal", start=start,
                                     reached=reached, collision=bool(r.info["collision"]), steps=r.steps))
    return rows
