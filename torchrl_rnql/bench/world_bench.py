"""``rnql-bench worlds``: every controller on every pair of a generated world set, one record per run.

A *unit* is one controller with one training seed (reactive controllers and the shipped modules have
no seed). Its runs are appended to ``--records`` as they end (JSON Lines, one atomic line each), after
one ``unit`` line holding the command, the commit, the machine and the controller's configuration; a
unit whose runs are all in the file is not run again, so the command resumes; one whose modules were
trained again to another end (:data:`SIGNATURE`) is, and its new runs replace the old (:func:`current_runs`). The compact
trajectories go to ``<records stem>_trajectories.jsonl.gz`` beside it, one gzip member (JSON Lines)
appended per world once its runs are recorded (a killed run loses at most one world's trajectories;
:func:`read_trajectories` reads the members whole and warns at a torn last one). The set is regenerated from its
seeds and checked against the committed manifest before anything runs (docs/unknown_worlds.md).
"""
from __future__ import annotations

import dataclasses
import pathlib
from typing import Optional

from torchrl_rnql.bench.records import BenchError, meta
from torchrl_rnql.bench.worlds import LEVELS
from torchrl_rnql.experiments.jsonlines import append_record, read_records

__all__ = ["SHIPPED", "SIGNATURE", "WorldBenchOptions", "append_trajectories", "controller_units", "current_runs",
           "read_trajectories", "run_world_bench", "trajectories_path"]

SHIPPED = {"rnql-shipped": "rnql", "bpql-shipped": "bpql"}
"""The paper's modules shipped with the package (``rnql-navigate``'s defaults), by controller name."""
LEARNED_TASKS = ("RNQL/Avoidance-v0", "RNQL/GoalSeeking-v0")


@dataclasses.dataclass
class WorldBenchOptions:
    records: str
    set: str = "reported"
    levels: tuple = LEVELS
    limit: Optional[int] = None
    controllers: tuple = ()
    """reactive controllers and shipped modules (:func:`controller_names`)"""
    suite_records: Optional[str] = None
    """the suite's robot records whose modules to drive (``rnql-bench run`` on the two robot tasks)"""
    algos: tuple = ()
    seeds: tuple = ()
    max_steps: int = 2000
    progress: bool = True
    switch_tuning: Optional[str] = None
    """the switch's tuning records (:mod:`~torchrl_rnql.bench.switch_tuning`): each learned algorithm at its
    chosen safe distance, its runs labelled ``<algo>:tuned``"""


def controller_names() -> list:
    from torchrl_rnql.bench import reactive

    return sorted(reactive.DEFAULTS) + sorted(SHIPPED)


def trajectories_path(records) -> pathlib.Path:
    path = pathlib.Path(records)
    return path.with_name(path.stem + "_trajectories.jsonl.gz")


def append_trajectories(path, lines) -> None:
    """Append ``lines`` (JSON-able dicts) to the gzip file ``path`` as one member, in one write, then fsync."""
    import gzip
    import json
    import os

    if not lines:
        return
    data = gzip.compress("".join(json.dumps(x) + "\n" for x in lines).encode(), mtime=0)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        if os.write(fd, data) != len(data):
            raise OSError(f"{path}: a short write of a trajectory member")
        os.fsync(fd)
    finally:
        os.close(fd)


def read_trajectories(path) -> list:
    """The trajectory lines of ``path`` ([] if there is none); a torn last member is skipped with a warning."""
    import gzip
    import json
    import warnings
    import zlib

    path = pathlib.Path(path)
    out: list = []
    if not path.exists():
        return out
    try:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            for line in fh:
                out.append(json.loads(line))
    except (EOFError, OSError, zlib.error, ValueError) as err:
        warnings.warn(f"{path}: a torn or corrupt trajectory member after {len(out)} lines ({err}); the rest skipped",
                      RuntimeWarning, stacklevel=2)
    return out


def _shipped_unit(name: str):
    from torchrl_rnql.bench.world_runs import learned_controller
    from torchrl_rnql.experiments.checkpoints import shipped_checkpoint
    from torchrl_rnql.experiments.navigation import load_behaviours

    algo = SHIPPED[name]
    paths = shipped_checkpoint("avoidance", algo), shipped_checkpoint("goal_seeking", algo)
    return dict(algo=name, seed=None, config=dict(modules=[p.name for p in paths]),
                make=lambda: learned_controller(*load_behaviours(*paths)))


def _reactive_unit(name: str):
    from torchrl_rnql.bench import reactive

    return dict(algo=name, seed=None, config=dict(reactive.DEFAULTS[name]),
                make=lambda: (lambda env: reactive.make_controller(name, env)))


def _suite_units(o: WorldBenchOptions, safe_distance: Optional[dict] = None) -> list:
    from torchrl_rnql.bench.world_runs import learned_controller
    from torchrl_rnql.experiments.navigation import load_behaviours

    path = pathlib.Path(o.suite_records)
    if not path.is_file():
        raise BenchError(f"--suite_records: no record file {path}")
    modules = path.with_name(path.stem + "_modules")
    by: dict = {}
    for r in read_records(path):  # a run trained alone (--alone) is preferred to a batched one of the same seed
        k = (r["task"], r["algo"], r["seed"])
        if r.get("protocol", "v1") == "v1" and (k not in by or r.get("alone")):
            by[k] = r
    units = []
    for algo in o.algos:
        for seed in o.seeds:
            recs = [by.get((task, algo, int(seed))) for task in LEARNED_TASKS]
            missing = [t for t, r in zip(LEARNED_TASKS, recs) if r is None]
            if missing:
                raise BenchError(f"{path}: no {missing} record of {algo} seed {seed} (train it with rnql-bench run "
                                 f"--tasks {' '.join(LEARNED_TASKS)} --algos {algo} --seeds {seed})")
            paths = [modules / r["module"] if r.get("module") else None for r in recs]
            config = dict(modules=[str(p.relative_to(modules)) if p else None for p in paths],
                          solved=[bool(r["solved"]) for r in recs],
                          train_wall_s=round(sum(r["wall_s"] for r in recs), 3), alone=all(r.get("alone") for r in recs),
                          train_frames=sum(int(r.get("frames", 0)) for r in recs),
                          batch_wall_s=[(r.get("batch") or {}).get("wall_s") for r in recs])
            if None in paths:
                config["error"] = "a module is missing: its training failed (" + "; ".join(
                    str(r.get("error")) for r in recs if not r.get("module")) + ")"
            d_s = None if safe_distance is None else safe_distance.get(algo)
            if safe_distance is not None and d_s is None:
                raise BenchError(f"--switch_tuning: no tuned safe distance for {algo}")
            if d_s is not None:
                config["safe_distance"] = d_s
            ok = None not in paths
            units.append(dict(algo=algo if d_s is None else f"{algo}:tuned", seed=int(seed), config=config,
                              paths=paths if ok else None,
                              make=(lambda p=paths, d=d_s: learned_controller(*load_behaviours(*p), safe_distance=d))
                              if ok else None))
    return units


def controller_units(o: WorldBenchOptions) -> list:
    """The units of ``o``: each ``dict(algo, seed, config, make)``, ``make()`` giving ``env -> policy``
    (None: the unit has no controller, its runs count as failures)."""
    units = []
    for name in o.controllers:
        if name in SHIPPED:
            units.append(_shipped_unit(name))
        elif name in controller_names():
            units.append(_reactive_unit(name))
        else:
            raise BenchError(f"--controllers: unknown {name!r}; choose from {controller_names()}")
    if o.algos or o.seeds or o.suite_records:
        if not (o.algos and o.seeds and o.suite_records):
            raise BenchError("--suite_records, --algos and --seeds go together (the learned modules to drive)")
        tuned = None
        if o.switch_tuning:
            from torchrl_rnql.bench.switch_tuning import chosen

            if not pathlib.Path(o.switch_tuning).is_file():
                raise BenchError(f"--switch_tuning: no tuning records {o.switch_tuning}")
            tuned = chosen(o.switch_tuning)
        units += _suite_units(o, tuned)
    if not units:
        raise BenchError("nothing to run: give --controllers, or --suite_records with --algos and --seeds")
    return units


def tune_switch(o: WorldBenchOptions, argv=None) -> str:
    """Tune the safe distance of ``o.algos`` on the tuning worlds (:mod:`~torchrl_rnql.bench.switch_tuning`),
    write the records to ``o.records``; the table and the choices."""
    import sys
    import time

    from torchrl_rnql.bench import reactive_tuning as rt
    from torchrl_rnql.bench import switch_tuning as st

    if not (o.algos and o.seeds and o.suite_records) or o.controllers:
        raise BenchError("--tune_switch: give --suite_records, --algos and --seeds (the tuning seeds), no --controllers")
    from torchrl_rnql.bench.protocol_v2 import REPORTED_SEEDS

    if set(o.seeds) & set(REPORTED_SEEDS):
        raise BenchError(f"--tune_switch: seeds {sorted(o.seeds)} include reported seeds "
                         f"({REPORTED_SEEDS[0]}-{REPORTED_SEEDS[-1]})")

    def units_of(algo, seeds):
        return _suite_units(WorldBenchOptions(records=o.records, suite_records=o.suite_records, algos=(algo,),
                                              seeds=tuple(seeds)))

    started = time.perf_counter()
    records = st.tune_switch(units_of, o.algos, o.seeds)
    labels = [w[0] for w in rt.tuning_worlds()]
    header = {"worlds": labels, "set": "tuning", "per_level": rt.TUNING_PER_LEVEL, "seeds": list(o.seeds),
              "suite_records": str(o.suite_records), "max_steps": rt.MAX_STEPS,
              "wall_s": round(time.perf_counter() - started, 1), **meta(argv),
              "command": " ".join(["rnql-bench", *(sys.argv[1:] if argv is None else argv)])}
    st.write(o.records, records, header)
    lines = ["| algorithm | safe distance | success | mean steps |", "|---|---|---|---|"]
    lines += [f"| {r['controller']} | {r['params']['safe_distance']:g} | {r['success']}/{r['runs']} | "
              f"{'-' if r['mean_steps'] is None else format(r['mean_steps'], '.0f')} |" for r in records]
    lines += [f"chosen {a}: d_s = {d:g}" for a, d in st.chosen(o.records).items()]
    return "\n".join(lines)


def run_world_bench(o: WorldBenchOptions, argv=None) -> list:
    """Run every missing unit of ``o`` on its world set; all the run records of ``o.records``."""
    from torchrl_rnql.bench.world_runs import no_module_record, run_worlds
    from torchrl_rnql.bench.worlds import SETS, check_set

    if o.set not in SETS:
        raise BenchError(f"--set: expected one of {list(SETS)}, got {o.set!r}")
    bad = [lv for lv in o.levels if lv not in LEVELS]
    if bad or not o.levels:
        raise BenchError(f"--levels: expected some of {list(LEVELS)}, got {list(o.levels)}")
    if o.limit is not None and o.limit < 1:
        raise BenchError(f"--limit: expected >= 1, got {o.limit}")
    if o.max_steps < 1:
        raise BenchError(f"--max_steps: expected >= 1, got {o.max_steps}")
    units = controller_units(o)
    set_hash, worlds = check_set(o.set, o.levels, o.limit)  # the regenerated worlds are those of the manifest
    pairs = [(bw.name, p.start) for bw in worlds for p in bw.pairs]
    held = read_records(o.records)
    heads = {(r["algo"], r["seed"]): r for r in held if r.get("kind") == "unit"}  # each unit's latest
    done = {}
    for r in current_runs(held):
        done.setdefault((r["algo"], r["seed"]), set()).add((r["world"], r["start"]))
    m = meta(argv)
    bar = None
    if o.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(units) * len(pairs), desc="rnql-bench worlds", unit="run")
    for unit in units:
        last = heads.get((unit["algo"], unit["seed"]))
        changed = last is not None and _signature(last["config"]) != _signature(unit["config"])
        have = set() if changed else done.get((unit["algo"], unit["seed"]), set())
        todo = [bw for bw in worlds if any((bw.name, p.start) not in have for p in bw.pairs)]
        if bar is not None:
            bar.update(len(pairs) - sum(len(bw.pairs) for bw in todo))
        if not todo:
            continue
        head = dict(kind="unit", algo=unit["algo"], seed=unit["seed"], set=o.set, set_hash=set_hash,
                    levels=list(o.levels), limit=o.limit, max_steps=o.max_steps, config=unit["config"], meta=m,
                    **({"replaces": True} if changed else {}))
        append_record(o.records, head)
        base = dict(kind="run", algo=unit["algo"], seed=unit["seed"])
        pending: list = []  # the trajectories of the world being run

        def flush():
            append_trajectories(trajectories_path(o.records), pending)
            pending.clear()

        def keep(rec, traj, base=base):
            if pending and pending[-1]["world"] != rec["world"]:
                flush()
            append_record(o.records, dict(base, **rec))
            pending.append(dict(algo=base["algo"], seed=base["seed"], world=rec["world"], start=rec["start"],
                                ending=rec["ending"], xy=traj))
            if bar is not None:
                bar.update(1)

        if unit["make"] is None:  # no module to drive: every run is a failure, recorded as such
            for bw in todo:
                for p in bw.pairs:
                    if (bw.name, p.start) not in have:
                        keep(no_module_record(bw, p), [])
            flush()
            continue
        run_worlds(todo, unit["make"](), max_steps=o.max_steps, on_run=keep, skip=have)
        flush()
    if bar is not None:
        bar.close()
    return current_runs(read_records(o.records))


SIGNATURE = ("modules", "solved", "train_frames", "safe_distance", "error")
"""The fields of a unit's ``config`` that say what it drives: a unit whose modules were trained again to
another outcome (or switched at another safe distance) is run again (its timings may differ freely)."""


def _signature(config: dict) -> tuple:
    return tuple(repr(config.get(k)) for k in SIGNATURE)


def current_runs(records) -> list:
    """The run records that count, in file order: those of each unit after its latest head that
    ``replaces`` (a unit run again because what it drives changed, :data:`SIGNATURE`); the earlier runs
    stay in the file, for the record, but no longer count. A unit resumed after a kill keeps its runs."""
    cut: dict = {}
    for i, r in enumerate(records):
        if r.get("kind") == "unit" and r.get("replaces"):
            cut[(r["algo"], r["seed"])] = i
    return [r for i, r in enumerate(records) if r.get("kind") == "run" and i > cut.get((r["algo"], r["seed"]), -1)]

