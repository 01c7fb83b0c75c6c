"""The paper's evaluation protocol: which algorithms, which worlds and starts, and one trial of each.

Yang, Shi & Rong (2016), Tables 2-5 and the combined navigation (Figs. 13-17), for:

* ``rnql``     - RNQL as the paper states it: OS-ELM with one covariance P (LSQI start, eq. 13);
* ``rnql-pa``  - RNQL with one P per action (our working variant; see docs/experiments.md);
* ``rnql-pa-original`` - the same with the original OS-ELM start (Table 3's ablation);
* ``rnql-pa-noforward`` - the same without the avoidance reward's forward term (its ablation);
* ``bpql``     - the backpropagation baseline;
* ``dqn``      - TorchRL's DQN (an MLP, replay, a target network, Adam): an extra reference.

Each algorithm runs with its tuned options (:mod:`~torchrl_rnql.experiments.tuning`: the same
budget for each, on seeds disjoint from the reported ones).

A trial trains one behaviour module through TorchRL, then tests the frozen greedy policy on the lean
numpy path. :func:`run_trial` trains one alone (:func:`~torchrl_rnql.experiments.training.train`);
:func:`run_trial_batch` trains the seeds of one ``(kind, algo)`` as one batch of learners
(:func:`~torchrl_rnql.experiments.batched_training.train_batch`, docs/batched.md) and tests each as
:func:`run_trial` does. :func:`run_protocol` runs those units, then their trials' greedy tests and
the combined navigation (:func:`navigate_trial`: each trial's two modules switched by eq. 9), as jobs
of one pool of spawned worker processes; :func:`run_all_trials` is the same without the navigation,
:func:`navigate_all` the navigation in this process.

Trial records are plain data (JSON lines in ``trials.jsonl``); a record's ``checkpoint`` is relative
to the run directory, so that a run directory can be moved and re-rendered (``--from-trials``).
"""
from __future__ import annotations

import concurrent.futures as futures
import dataclasses
import json
import math
import pathlib
import re
from typing import IO, Callable, Optional

from torchrl_rnql.experiments.greedy_tests import TRACK_EVERY, compact_tracks, greedy_tests

__all__ = ["ALGORITHMS", "AVOIDANCE_ALGOS", "AVOIDANCE_TEST_WORLDS", "GOAL_ALGOS", "GOAL_TEST_STARTS",
           "NAV_ALGOS", "NAV_CASES", "NAV_STARTS", "QUICK", "Protocol", "checkpoint_path", "navigate_all",
           "navigate_trial", "run_all_trials", "run_protocol", "run_trial", "run_trial_batch",
           "evaluate_trial", "evaluate_trials", "train_trial_batch", "UNITS"]

ALGORITHMS = {
    # name: (TrainConfig overrides, label)
    "rnql": (dict(algo="rnql", init="lsqi", covariance="shared"), "RNQL (shared P, as in the paper)"),
    "rnql-pa": (dict(algo="rnql", init="lsqi", covariance="per_action"), "RNQL (per-action P)"),
    "rnql-pa-original": (dict(algo="rnql", init="original", covariance="per_action"),
                         "RNQL (per-action P, original OS-ELM start)"),
    "rnql-pa-noforward": (dict(algo="rnql", init="lsqi", covariance="per_action", forward_reward=0.0),
                          "RNQL (per-action P, no forward reward term)"),
    "bpql": (dict(algo="bpql"), "BPQL"),
    "dqn": (dict(algo="dqn"), "DQN (TorchRL; an extra reference)"),
    "rnql-robust": (dict(algo="rnql", preset="robust"), "RNQL, robust preset (docs/robust.md; not in the paper)"),
}
"""The compared algorithms: their :class:`~torchrl_rnql.experiments.config.TrainConfig` overrides and labels."""
AVOIDANCE_ALGOS = ["rnql", "rnql-pa", "rnql-pa-original", "rnql-pa-noforward", "bpql", "dqn"]
GOAL_ALGOS = ["rnql", "rnql-pa", "bpql", "dqn"]
NAV_ALGOS = ["rnql-pa", "bpql", "rnql", "dqn"]
AVOIDANCE_TEST_WORLDS = ["simple", "complex", "maze"]
GOAL_TEST_STARTS = ["test_1", "test_2", "test_3", "test_4"]
NAV_CASES = [("simple", None), ("complex", None), ("maze", "near"), ("maze", "far")]
NAV_STARTS = ["nav_1", "nav_2", "nav_3", "nav_4"]
UNITS = [("avoidance", a) for a in AVOIDANCE_ALGOS] + [("goal_seeking", a) for a in GOAL_ALGOS]
"""The training units of :func:`run_protocol`: one ``(kind, algo)`` each, its seeds trained as one batch."""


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
    tuned: bool = True                 # each algorithm's tuned options (docs/results.md, "Tuning")


QUICK = Protocol(trials=2, avoidance_steps=1_500, goal_steps=1_000, success_steps=2_000, goal_check_steps=500,
                 nav_steps=500)
"""A couple of minutes: few trials and small caps (``rnql-reproduce --quick``)."""


def checkpoint_path(record: dict, root) -> pathlib.Path:
    """The module file of a trial record; a relative ``checkpoint`` is relative to the run directory ``root``."""
    return pathlib.Path(root) / record["checkpoint"]


# ------------------------------------------------------------------------------------------ trials
def _train_config(kind: str, algo: str, seed: int, proto: Protocol, *, tuned: Optional[bool] = None):
    """The :class:`~torchrl_rnql.experiments.config.TrainConfig` of trial ``(kind, algo, seed)``.

    With ``tuned`` (default: ``proto.tuned``) the algorithm's tuned options
    (:func:`~torchrl_rnql.experiments.tuning.tuned_overrides`) replace the protocol's defaults; the
    options that define the algorithm (:data:`ALGORITHMS`) always win.
    """
    from torchrl_rnql.experiments.config import make_config
    from torchrl_rnql.experiments.tuning import tuned_overrides

    overrides, _ = ALGORITHMS[algo]
    options = dict(task=kind, seed=seed, num_hidden=proto.num_hidden, check_every=proto.check_every,
                   tensorboard=False, progress=False,
                   max_train_steps=proto.avoidance_steps if kind == "avoidance" else proto.goal_steps,
                   success_steps=proto.success_steps if kind == "avoidance" else proto.goal_check_steps)
    if proto.tuned if tuned is None else tuned:
        options.update(tuned_overrides(algo))
    return make_config(**{**options, **overrides})


def _rel_dir(algo: str) -> pathlib.Path:
    # rnql and rnql-pa share a run name (they differ in the covariance only): one folder per algorithm.
    return pathlib.Path("checkpoints") / algo


def _failure_kind(message: str) -> Optional[str]:
    """``"init"`` or ``"numerical"`` for the ways the original OS-ELM start fails, else None.

    A rank-deficient initial chunk starts from its pseudo-inverse (docs/oselm.md); one so
    ill-conditioned that its P0 is not finite or not positive definite in float64 cannot start
    ("init"; "singular" is the message of older versions, which refused any rank-deficient chunk).
    A less ill-conditioned one gives a P0 so large that a later rank-1 update would leave P
    indefinite (the math core refuses it: "numerical").
    """
    if "singular" in message or "P0 is not" in message:
        return "init"
    if "numerically unsafe" in message:
        return "numerical"
    return None


def _failed_record(kind: str, algo: str, seed: int, failure: str, message: str) -> dict:
    return dict(kind=kind, algo=algo, seed=seed, converged=False, init_failed=failure == "init", failure=failure,
                error=message, train_steps=0, train_time_s=math.nan, check_time_s=0.0, collisions=0,
                lsqi_lambda=math.nan, checkpoint="", learning_curve=[], tests={})


def _trained_record(kind: str, algo: str, seed: int, result) -> dict:
    """A trained trial's record, its ``tests`` still empty (:func:`~torchrl_rnql.experiments.greedy_tests.greedy_tests` fills them)."""
    return dict(kind=kind, algo=algo, seed=seed, init_failed=False, failure="", converged=result.converged,
                train_steps=result.train_steps, train_time_s=result.train_time_s, check_time_s=result.check_time_s,
                collisions=result.collisions, lsqi_lambda=result.lsqi_lambda,
                checkpoint=str(_rel_dir(algo) / f"{result.config.run_name}.pt"),
                learning_curve=[[int(step), int(value)] for step, value in result.learning_curve], tests={},
                check_tracks=compact_tracks(result.check_tracks, kind))


def run_trial(kind: str, algo: str, seed: int, proto: Protocol, root: str) -> dict:
    """One trial alone: train one module with :func:`~torchrl_rnql.experiments.training.train`, then
    test it greedily. Returns plain data.

    The module is written to ``<root>/checkpoints/<algo>/<run_name>.pt``; the record's ``checkpoint``
    is that path relative to ``root``. :func:`run_all_trials` trains the seeds in batches instead
    (:func:`run_trial_batch`).
    """
    import torch

    from torchrl_rnql.experiments.training import train

    torch.set_num_threads(1)
    cfg = _train_config(kind, algo, seed, proto)
    try:
        result = train(cfg, pathlib.Path(root) / _rel_dir(algo), overwrite=True)  # the protocol owns its folders
    except ValueError as err:
        failure = _failure_kind(str(err))
        if failure is None:
            raise
        return _failed_record(kind, algo, seed, failure, str(err))
    record = _trained_record(kind, algo, seed, result)
    record["tests"] = greedy_tests(kind, result.net, cfg, proto)  # every test run, the check's too
    del record["check_tracks"]
    return dict(record, track_every=TRACK_EVERY) if kind == "avoidance" else record


def _with(cfg, overrides: Optional[dict]):
    """``cfg`` with ``overrides`` applied and validated (``cfg`` itself when there are none)."""
    if not overrides:
        return cfg
    from torchrl_rnql.experiments.config import make_config

    return make_config(**{**dataclasses.asdict(cfg), **overrides})


_ONE_LEARNER = re.compile(r"^learner (\d+): ")
_SOME_LEARNERS = re.compile(r"\blearners \[([0-9, ]+)\]")


def _failed_learners(message: str) -> list[int]:
    """The batch positions a batched learner's error names (``"learner 3: ..."``, ``"for learners [3, 7]"``)."""
    one = _ONE_LEARNER.match(message)
    if one:
        return [int(one.group(1))]
    some = _SOME_LEARNERS.search(message)
    return sorted({int(i) for i in some.group(1).split(",") if i.strip()}) if some else []


def train_trial_batch(kind: str, algo: str, seeds, proto: Protocol, root: str,
                      overrides: Optional[dict] = None, preset_options: Optional[dict] = None) -> list[dict]:
    """Train trials ``(kind, algo, seed)`` for every seed in ``seeds`` as one batch of learners
    (:func:`~torchrl_rnql.experiments.batched_training.train_batch`); their records, in the order of
    ``seeds``, with ``tests`` still empty for the trained ones (:func:`evaluate_trial` fills them).

    A learner whose start fails (the original OS-ELM start: a singular ``H0``, or a numerically unsafe
    update) stops the batch: it is recorded as failed, as :func:`run_trial` records it, and the other
    seeds are trained again as a batch. Each learner of a batch computes what it computes alone, so
    the others' results do not depend on the failed one. ``overrides`` replace options of every
    trial's configuration (a sensitivity study; validated by ``make_config``); ``preset_options``
    override fields of the robust preset (``train_batch``'s).
    """
    import torch

    from torchrl_rnql.experiments.batched_training import train_batch

    torch.set_num_threads(1)
    out = pathlib.Path(root) / _rel_dir(algo)
    records: dict[int, dict] = {}
    pending = [int(s) for s in seeds]
    while pending:
        cfgs = [_with(_train_config(kind, algo, s, proto), overrides) for s in pending]
        try:
            results = train_batch(cfgs, out, preset_options=preset_options, overwrite=True)
        except ValueError as err:
            message = str(err)
            failure = _failure_kind(message)
            if failure is None:
                raise
            failed = [i for i in _failed_learners(message) if 0 <= i < len(pending)]
            if not failed:
                if len(pending) == 1:
                    failed = [0]
                else:
                    # the error names no learner: find the failing ones one batch of one at a time
                    for s in pending:
                        records.update((r["seed"], r) for r in train_trial_batch(kind, algo, [s], proto, root,
                                                                                 overrides, preset_options))
                    break
            detail = _ONE_LEARNER.sub("", message)  # the message train() gives for this seed alone
            for i in failed:
                records[pending[i]] = _failed_record(kind, algo, pending[i], failure, detail)
            pending = [s for i, s in enumerate(pending) if i not in failed]
            continue
        for s, result in zip(pending, results):
            records[s] = _trained_record(kind, algo, s, result)
        break
    return [records[int(s)] for s in seeds]


def evaluate_trial(record: dict, proto: Protocol, root: str, *, rerun_check: bool = False) -> dict:
    """A trained trial's record with its greedy tests (its module is read from its checkpoint);
    a failed trial's record as it is.

    A converged avoidance trial's tests from the check's starts (``simple/nav_1`` to ``nav_4``, or
    ``nav_1`` alone with ``check_starts="first"``) are its last stop-rule check, which passed; they
    are not run again unless ``rerun_check`` or the record lacks their tracks, ``check_tracks`` (a
    record already tested; see :func:`~torchrl_rnql.experiments.greedy_tests.greedy_tests`).
    """
    import torch

    from torchrl_rnql.experiments.checkpoints import load_module

    if record["failure"]:
        return record
    torch.set_num_threads(1)
    kind = record["kind"]
    net, ckpt = load_module(checkpoint_path(record, root), task=kind)
    # the options the module was trained and checked with (a checkpoint without check_starts: nav_1 only)
    trained = ckpt.get("config") if isinstance(ckpt.get("config"), dict) else {}
    used = {k: trained[k] for k in ("world", "success_steps", "forward_reward", "check_starts") if k in trained}
    cfg = dataclasses.replace(_train_config(kind, record["algo"], record["seed"], proto),
                              **{"check_starts": "first", **used})
    # a record without its check's tracks (one tested before) runs the check's starts again
    passed = record["converged"] and not rerun_check and "check_tracks" in record
    tests = greedy_tests(kind, net, cfg, proto, passed_check=passed, check_tracks=record.get("check_tracks"))
    out = {k: v for k, v in record.items() if k != "check_tracks"}
    return dict(out, tests=tests, track_every=TRACK_EVERY) if kind == "avoidance" else dict(out, tests=tests)


def evaluate_trials(records: list[dict], proto: Protocol, root: str) -> list[dict]:
    """:func:`evaluate_trial` for each record, in this process (as :func:`run_trial_batch` tests its batch)."""
    return [evaluate_trial(r, proto, root) for r in records]


def run_trial_batch(kind: str, algo: str, seeds, proto: Protocol, root: str) -> list[dict]:
    """The trials ``(kind, algo, seed)`` for every seed in ``seeds``, trained as one batch
    (:func:`train_trial_batch`) and then tested greedily as :func:`run_trial` tests one; the records,
    in the order of ``seeds``, with :func:`run_trial`'s keys and checkpoint layout."""
    return evaluate_trials(train_trial_batch(kind, algo, seeds, proto, root), proto, root)


def _key(record: dict):
    return record["kind"], record["algo"], record["seed"]


def run_all_trials(proto: Protocol, root, workers: int, records: Optional[IO[str]] = None,
                   progress: bool = True) -> list[dict]:
    """Every trial of the protocol in ``workers`` spawned processes; the records, sorted.

    Each record is also written to ``records`` (a text file) as one JSON line as soon as its trial
    is tested. :func:`run_protocol` without the navigation.
    """
    return run_protocol(proto, root, workers, records, progress=progress, navigate=False)[0]


def run_protocol(proto: Protocol, root, workers: int, records: Optional[IO[str]] = None, *,
                 progress: bool = True, navigate: bool = True, done: Optional[list[dict]] = None,
                 sink: Optional[Callable[[dict], None]] = None) -> tuple[list[dict], list[dict]]:
    """Every trial of the protocol and (``navigate``) the combined navigation, in ``workers`` spawned
    processes; ``(trial records sorted, navigation rows as navigate_all orders them)``.

    The jobs share one pool. Each unit of :data:`UNITS` trains all its seeds as one batch
    (:func:`train_trial_batch`); as soon as a unit is trained, each of its trials' greedy tests
    (:func:`evaluate_trial`) is a job of its own, so that one unit's long tests spread over every
    worker; as soon as both of an algorithm's units are trained, so is each seed's navigation
    (:func:`navigate_trial`). Each trial record is written to ``records`` (a text file) as one JSON
    line as soon as its trial is tested, and passed to ``sink``; the progress bar counts trials.

    ``done``: trial records of an interrupted run of the same protocol (a resume), not tested or written
    again; a unit all done is not trained again (its modules are in ``root``), a unit partly done is
    trained whole (the same batch, the same results). The navigation always runs.
    """
    from tqdm.auto import tqdm

    from torchrl_rnql.experiments.signals import worker_pool

    seeds, root = list(range(proto.trials)), str(root)
    finished_before = {_key(r): r for r in done or () if r["seed"] in seeds and (r["kind"], r["algo"]) in UNITS}
    results: list[dict] = list(finished_before.values())
    trained, units_done, nav = {}, set(), {}

    def navigation(algo):
        if navigate and algo in NAV_ALGOS and {("avoidance", algo), ("goal_seeking", algo)} <= units_done:
            for seed in seeds:
                pair = trained[("avoidance", algo, seed)], trained[("goal_seeking", algo, seed)]
                jobs[pool.submit(navigate_trial, *pair, proto, root)] = ("navigate", algo, seed)

    with worker_pool(workers) as pool, \
            tqdm(total=len(UNITS) * len(seeds), initial=len(results), desc="trials", disable=not progress) as bar:
        jobs = {}
        for kind, algo in UNITS:
            if all((kind, algo, s) in finished_before for s in seeds):
                units_done.add((kind, algo))
                trained.update(((kind, algo, s), finished_before[(kind, algo, s)]) for s in seeds)
                navigation(algo)
            else:
                jobs[pool.submit(train_trial_batch, kind, algo, seeds, proto, root)] = ("train", kind, algo)
        while jobs:
            ready, _ = futures.wait(jobs, return_when=futures.FIRST_COMPLETED)
            for job in ready:
                what = jobs.pop(job)
                finished = []
                if what[0] == "train":
                    _, kind, algo = what
                    units_done.add((kind, algo))
                    for r in job.result():
                        trained[_key(r)] = r
                        if _key(r) in finished_before:
                            continue
                        if r["failure"]:
                            finished.append(r)
                        else:
                            jobs[pool.submit(evaluate_trial, r, proto, root)] = ("test",)
                    navigation(algo)
                elif what[0] == "test":
                    finished = [job.result()]
                else:
                    nav[what[1:]] = job.result()
                for res in finished:
                    results.append(res)
                    if records is not None:
                        records.write(json.dumps(res) + "\n") and records.flush()
                    sink and sink(res)
                    bar.update(1)
    rows = [row for algo in NAV_ALGOS for seed in seeds for row in nav.get((algo, seed), [])]
    return sorted(results, key=_key), rows


# ------------------------------------------------------------------------------- combined navigation
def navigate_trial(avoidance: dict, goal_seeking: dict, proto: Protocol, root) -> list[dict]:
    """One trial's avoidance and goal-seeking modules (their records), switched by eq. 9, from every
    start of every case (numpy path); its rows of :func:`navigate_all`. No rows where either trial
    failed to start (it has no module)."""
    import torch

    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.navigation import navigate_lean, run_fields

    if not (avoidance["checkpoint"] and goal_seeking["checkpoint"]):
        return []
    torch.set_num_threads(1)
    avoid, _ = load_module(checkpoint_path(avoidance, root), task="avoidance")
    goal, _ = load_module(checkpoint_path(goal_seeking, root), task="goal_seeking")
    algo, seed = avoidance["algo"], avoidance["seed"]
    rows = []
    for world, goal_name in NAV_CASES:
        for start in NAV_STARTS:
            r, _ = navigate_lean(avoid, goal, world, goal_name, start, max_steps=proto.nav_steps)
            rows.append(dict(algo=algo, seed=seed, world=world, goal=goal_name or "goal", start=start, **run_fields(r)))
    return rows


def navigate_all(results: list[dict], proto: Protocol, root) -> list[dict]:
    """Trial i's avoidance and goal-seeking modules, switched by eq. 9, from every start (numpy path),
    in this process (:func:`run_protocol` runs the same in its pool)."""
    by = {_key(r): r for r in results}
    return [row for algo in NAV_ALGOS for seed in range(proto.trials)
            for row in navigate_trial(by[("avoidance", algo, seed)], by[("goal_seeking", algo, seed)], proto, root)]
