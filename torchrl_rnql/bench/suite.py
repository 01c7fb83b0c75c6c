"""Which runs a suite call makes, and the options they take (``rnql-bench run``; docs/benchmarks.md).

A call runs every (task, algorithm, seed) of its :class:`SuiteOptions` that its record file does not
hold yet, so the suite runs in pieces (one task or algorithm per call, even as parallel processes:
each record is one atomic append, :mod:`torchrl_rnql.bench.records`). The robot tasks' modules go to
``<records stem>_modules/`` beside the record file; navigation reuses the avoidance and goal-seeking
modules of the same algorithm and seed (training them first where missing).
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from typing import Optional

from torchrl_rnql.bench import protocol_v2
from torchrl_rnql.bench.records import BenchError, append_records, cut_by_another, key, load_records, meta, run_key
from torchrl_rnql.bench.tasks import (ALGOS, BATCHED_FIELDS, BATCHED_GYM, BOLTZMANN, GYM_TASKS,
                                      ROBOT_KINDS, TASKS, THRESHOLDS, default_frames)

PROTOCOLS = ("v1", "v2")

__all__ = ["SuiteOptions", "batched_fields", "check", "merge", "robust_fields", "run_suite"]


@dataclasses.dataclass
class SuiteOptions:
    """The runs of one suite call and their options (``rnql-bench run``'s flags; checked by :func:`check`)."""

    tasks: list
    algos: list
    seeds: list
    records: str
    """the run records (JSON Lines): read, and each new run appended"""
    frames: Optional[int] = None
    """budget of every run (default: per task and algorithm, ``bench.tasks.default_frames``)"""
    eval_every: int = 1000
    frames_per_batch: int = 50
    success_steps: int = 50_000
    robust: dict = dataclasses.field(default_factory=dict)
    """rnql-robust: preset fields to override (:func:`robust_fields`)"""
    overrides: dict = dataclasses.field(default_factory=dict)
    """rnql/bpql/dqn on the gym tasks: options to change (:func:`batched_fields`)"""
    tuned: bool = False
    tuning_dir: Optional[str] = None
    per_seed: bool = False
    progress: bool = True
    protocol: str = "v1"
    """"v1": a gym run stops at its first solve; "v2" (:mod:`.protocol_v2`): the whole budget, a final score"""
    alone: bool = False
    """v2, the batched algorithms: each seed as its own batch of one (the protocol's wall time alone)"""


def check(o: SuiteOptions) -> None:
    """BenchError naming the first problem of ``o`` (nothing has run or been written then)."""
    for name, given, known in (("--tasks", o.tasks, TASKS), ("--algos", o.algos, ALGOS)):
        unknown = [x for x in given if x not in known]
        if unknown:
            raise BenchError(f"{name}: unknown {unknown}; choose from {list(known)}")
    if not (o.tasks and o.algos and o.seeds):
        raise BenchError("a run needs --tasks, --algos and --seeds")
    if len(set(o.seeds)) != len(o.seeds) or min(o.seeds) < 0 or max(o.seeds) > 2**32 - 1:
        raise BenchError(f"--seeds: expected distinct seeds in [0, 2**32 - 1], got {o.seeds}")
    for name in ("frames", "eval_every", "frames_per_batch", "success_steps"):
        value = getattr(o, name)
        if value is not None and value < 1:
            raise BenchError(f"--{name}: must be >= 1, got {value}")
    if o.eval_every % o.frames_per_batch:
        raise BenchError(f"--eval_every ({o.eval_every}) must be a multiple of --frames_per_batch ({o.frames_per_batch})")
    if o.protocol not in PROTOCOLS:
        raise BenchError(f"--protocol: expected one of {list(PROTOCOLS)}, got {o.protocol!r}")
    if o.protocol == "v2" and any(t not in GYM_TASKS for t in o.tasks):
        raise BenchError(f"--protocol v2 applies to the gym tasks {list(GYM_TASKS)} (the robot tasks keep their "
                         "stop rule)")
    if o.alone and o.protocol != "v2" and any(t not in ROBOT_KINDS for t in o.tasks):
        raise BenchError("--alone: a v2 option on the gym tasks (add --protocol v2), or the robot tasks "
                         f"{list(ROBOT_KINDS)} alone (each seed trained by itself: the training wall time alone)")
    if o.overrides and any(t not in GYM_TASKS for t in o.tasks):
        raise BenchError("--set applies to the gym tasks (the robot tasks run the protocol's tuned options)")
    if o.tuned and o.overrides:
        raise BenchError("--tuned and --set: a tuning run (--set) starts from the untuned defaults")
    if o.tuned and any(s in protocol_v2.TUNING_SEEDS for s in o.seeds):
        raise BenchError(f"--tuned: seeds {protocol_v2.TUNING_SEEDS[0]}-{protocol_v2.TUNING_SEEDS[-1]} are the tuning "
                         "seeds the choice was made on; report others")
    if o.tuned:  # the choice of every tuned cell, from its records: said now, not after other runs
        from torchrl_rnql.bench import tuning

        for task in (t for t in o.tasks if t in tuning.TASKS):
            for algo in (a for a in o.algos if a in BATCHED_GYM):
                try:
                    tuning.choose(task, algo, tuning.TUNE_DIR if o.tuning_dir is None else o.tuning_dir)
                except tuning.TuningError as err:
                    raise BenchError(f"--tuned: {err}") from None
    for algo in (a for a in ("sb3-dqn", "sb3-ppo") if a in o.algos):
        from torchrl_rnql.bench.sb3 import require_sb3

        require_sb3(algo)
    if "LunarLander-v3" in o.tasks:
        try:
            import Box2D  # noqa: F401
        except ImportError:
            raise BenchError("LunarLander-v3 needs Box2D, in the bench extra: pip install 'torchrl-rnql[bench]' "
                             "(or pip install box2d)") from None
    load_records(o.records)  # a file that is not a record file: said now, not after the first run


def robust_fields(pairs) -> dict:
    """``FIELD=VALUE`` pairs as preset overrides (values parsed as JSON: numbers, lists, true/false)."""
    import dataclasses

    if not pairs:
        return {}

    from torchrl_rnql.robust import ROBUST

    known, out = {f.name for f in dataclasses.fields(ROBUST)}, {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in known:
            raise BenchError(f"--robust: expected FIELD=VALUE with FIELD one of {sorted(known)}, got {pair!r}")
        try:
            parsed = "auto" if (name, value) == ("input_scale", "auto") else json.loads(value)
        except json.JSONDecodeError:
            raise BenchError(f"--robust {name}: {value!r} is not a number, list or true/false") from None
        out[name] = tuple(parsed) if isinstance(parsed, list) else parsed
    from torchrl_rnql.robust import check_refit_options

    p = dataclasses.replace(ROBUST, **out)
    try:
        check_refit_options(ridge=p.ridge, refit_every=p.refit_every, refit_fraction=p.refit_fraction, sweeps=p.sweeps,
                            capacity=p.capacity, ridge_per_row=p.ridge_per_row, polyak=p.polyak)
    except (ValueError, TypeError) as err:
        raise BenchError(f"--robust: {err}") from None
    return out


def batched_fields(pairs, algos) -> dict:
    """``FIELD=VALUE`` pairs (values parsed as JSON) as options of every algorithm in ``algos``."""
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        known = set(BOLTZMANN).union(*(BATCHED_FIELDS[a] for a in algos)) if algos else set()
        if not algos:
            raise BenchError(f"--set applies to {sorted(BATCHED_FIELDS)} on the gym tasks; --algos has none")
        if not sep or name not in known:
            raise BenchError(f"--set: expected FIELD=VALUE with FIELD one of {sorted(known)}, got {pair!r}")
        missing = [a for a in algos if name not in BOLTZMANN and name not in BATCHED_FIELDS[a]]
        if missing:
            raise BenchError(f"--set {name}: not an option of {missing}")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:  # a bare word: a string option (covariance=per_action)
            parsed = value
        out[name] = tuple(parsed) if isinstance(parsed, list) else parsed
    if out:  # build each algorithm's learner once, tiny, so a bad value is a usage error now, not mid-run
        from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner

        for algo in algos:
            try:
                make_batched_learner(algo, 2, 2, [0], **{k: v for k, v in out.items() if k not in BOLTZMANN})
                BatchedBoltzmann([0], **{**BOLTZMANN, **{k: v for k, v in out.items() if k in BOLTZMANN}})
            except (ValueError, TypeError) as err:
                raise BenchError(f"--set ({algo}): {err}") from None
    return out


def _say(r: dict) -> None:
    solved = f"solved at {r['frames_to_solve']}" if r["solved"] else "not solved"
    if r.get("protocol") == "v2":
        solved = (f"v2 final score {r['final_score']:.1f} ({'solved' if r['solved'] else 'not solved'}), "
                  f"first at the threshold {r['frames_to_threshold']}, auc {r['auc']}, stays {r['stays_solved']}")
    print(f"{r['task']} {r['algo']} seed {r['seed']}: {solved}, final {r['final_greedy_return']}, "
          f"{r['wall_s']:.1f} s{'; error: ' + r['error'] if r.get('error') else ''}", flush=True)


def run_suite(o: SuiteOptions, argv=None) -> list[dict]:
    """Run every (task, algorithm, seed) of ``o`` missing from ``o.records``, appending each record as it
    finishes (with :func:`~torchrl_rnql.bench.records.meta` of the command ``argv``); all the records."""
    import torch

    check(o)
    torch.set_num_threads(1)
    path = pathlib.Path(o.records)
    modules = path.with_name(path.stem + "_modules")
    records, m = load_records(path), meta(argv)

    def done(task, algo, seed):  # v2: a batched algorithm's record is "alone" with --alone; the others' always
        alone = o.protocol == "v2" and (o.alone or algo not in BATCHED_GYM and (algo != "rnql-robust" or o.per_seed))
        alone = alone or (o.alone and task in ROBOT_KINDS)
        return any(key(r) == run_key(task, algo, seed, o.protocol, alone) and not cut_by_another(r) for r in records)

    def keep(new):
        nonlocal records
        for r in new:
            r["meta"] = dict(m, load_avg=[round(x, 2) for x in os.getloadavg()])  # the machine's load at the end
            _say(r)
        records = append_records(path, new)

    def robot(task, algo, seeds):
        from torchrl_rnql.bench.robot_runs import run_robot

        todo = [s for s in seeds if not done(task, algo, s)]
        for batch in ([[s] for s in todo] if o.alone else [todo] if todo else []):  # --alone: one seed at a time
            new = run_robot(task, algo, batch, o.frames or default_frames(task, algo, o.protocol), o.success_steps, modules, o.robust)
            keep([dict(r, alone=True) for r in new] if o.alone else new)

    for task in o.tasks:
        for algo in o.algos:
            skipped = [s for s in o.seeds if done(task, algo, s)]
            if skipped:
                print(f"{task} {algo}: seeds {skipped} already in {path}, skipped")
            todo = [s for s in o.seeds if s not in skipped]
            if task in GYM_TASKS:
                import gymnasium as gym

                from torchrl_rnql.bench import gym_runs

                if gym.spec(task).reward_threshold != THRESHOLDS[task]:  # pragma: no cover - a gymnasium change
                    raise BenchError(f"{task}: gymnasium's reward_threshold is no longer {THRESHOLDS[task]}")
                budget = o.frames or default_frames(task, algo, o.protocol)
                if (algo in BATCHED_GYM or algo == "rnql-robust" and not o.per_seed) and todo:  # one batch
                    for batch in ([[s] for s in todo] if o.alone else [todo]):  # --alone: batches of one
                        keep(gym_runs.run_gym_batch(task, algo, batch, budget, o.eval_every, o.progress, o.robust,
                                                    o.overrides, o.tuned, o.tuning_dir, o.protocol, o.alone))
                    continue
                for s in todo:
                    if algo in ("sb3-dqn", "sb3-ppo"):
                        from torchrl_rnql.bench.sb3 import run_sb3

                        keep([run_sb3(task, s, budget, o.eval_every, o.progress, algo=algo, protocol=o.protocol)])
                    else:
                        keep([gym_runs.run_gym(task, algo, s, budget, o.eval_every, o.frames_per_batch, o.progress,
                                               o.protocol)])
            elif task in ROBOT_KINDS:
                robot(task, algo, todo)
            elif todo:  # navigation: the two modules of each seed (trained here as batches when missing)
                from torchrl_rnql.bench.robot_runs import run_navigation

                for module_task in ROBOT_KINDS:
                    robot(module_task, algo, todo)
                by = {key(r): r for r in records}
                keep([run_navigation(task, algo, s, by[("RNQL/Avoidance-v0", algo, s)],
                                     by[("RNQL/GoalSeeking-v0", algo, s)], modules) for s in todo])
    return records


def merge(paths, into) -> list[dict]:
    """Append the runs of the record files ``paths`` that ``into`` lacks (the first of each run wins)."""
    return append_records(into, [r for p in paths for r in load_records(p)])

