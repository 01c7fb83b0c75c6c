"""Sweeps over seeds x hyperparameters (``rnql-sweep``; docs/sweeps.md).

A sweep is a grid: every combination of the ``grid`` values, each trained with every seed, on top
of a base :class:`~torchrl_rnql.experiments.config.TrainConfig`. A *cell* is one (configuration,
seed). The cells of one grid point are a work unit (at most ``learners_per_unit`` of them), trained
as one batch of learners; a unit runs on one worker - a Ray task (``backend="ray"``, a local Ray
instance or a cluster at ``address``) or a spawned process (``backend="local"``). Each finished cell is
one JSON line appended to ``<out>/results.jsonl`` (never rewritten); a sweep started again with
``resume`` skips the cells already there, so an interrupted sweep resumes without rerunning them.

A cell's record says how its training ended and how its frozen greedy policy does from every start
of its test, counting each way a run can end: ``reached`` (the step cap without collision, or the
goal), ``collision``, ``stall`` (:class:`~torchrl_rnql.experiments.behaviours.StallDetector`) and
``cap`` (goal seeking only: the step cap without reaching the goal).
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import pathlib
from typing import Any, Callable, Iterable, Optional

__all__ = ["Cell", "SweepSpec", "cell_key", "make_cells", "make_units", "plot_success", "read_results", "run_cells", "run_sweep",
           "success_table"]

_TEST_STARTS = {"avoidance": ["nav_1", "nav_2", "nav_3", "nav_4"],
                "goal_seeking": ["train", "test_1", "test_2", "test_3", "test_4"]}


@dataclasses.dataclass
class SweepSpec:
    """What to sweep: ``grid`` (option -> values) x ``seeds`` on top of ``base`` options."""

    grid: dict[str, list[Any]]
    seeds: list[int]
    base: dict[str, Any] = dataclasses.field(default_factory=dict)
    test_steps: Optional[int] = None
    """greedy steps of each test run (default: the config's success_steps)"""


Cell = dict  # {"key": str, "config": dict} - plain data, so that it pickles to any worker


def cell_key(config: dict) -> str:
    """A stable name of a cell: its options (those of the grid, the base and the seed), as sorted JSON."""
    return json.dumps(config, sort_keys=True)


def make_cells(spec: SweepSpec) -> list[Cell]:
    """Every (grid point, seed), validated by :func:`make_config` before anything runs."""
    from torchrl_rnql.experiments.config import ConfigError, make_config

    if not spec.seeds:
        raise ConfigError("seeds: a sweep needs at least one seed")
    if "seed" in spec.grid or "seed" in spec.base:
        raise ConfigError("seed: give the seeds as the sweep's seeds, not in the grid or the base")
    names = sorted(spec.grid)
    for name in names:
        if not isinstance(spec.grid[name], list) or not spec.grid[name]:
            raise ConfigError(f"grid.{name}: expected a non-empty list of values, got {spec.grid[name]!r}")
    from torchrl_rnql.experiments.config import check_seed

    for seed in spec.seeds:
        check_seed("seeds", seed)
    if len(set(spec.seeds)) != len(spec.seeds):
        raise ConfigError(f"seeds: expected distinct seeds, got {spec.seeds}")
    if spec.test_steps is not None and (isinstance(spec.test_steps, bool) or not isinstance(spec.test_steps, int)
                                        or spec.test_steps < 1):
        raise ConfigError(f"test_steps: expected an int >= 1 (or null), got {spec.test_steps!r}")
    cells, worlds = [], {}
    for values in itertools.product(*(spec.grid[n] for n in names)):
        for seed in spec.seeds:
            config = {**spec.base, **dict(zip(names, values)), "seed": seed, "progress": False, "tensorboard": False}
            cfg = make_config(**config)  # raises ConfigError naming the key
            place = (cfg.task, cfg.world)
            if place not in worlds:
                worlds[place] = _check_test_world(cfg)
            cells.append({"key": cell_key(config), "config": config, "test_steps": spec.test_steps})
    return cells


def _check_test_world(cfg) -> None:
    """ConfigError unless ``cfg``'s world loads and has every start its tests run from."""
    import rnql_envs

    from torchrl_rnql.experiments.behaviours import TASKS
    from torchrl_rnql.experiments.config import ConfigError

    name = cfg.world or TASKS[cfg.task].default_world
    try:
        world = rnql_envs.World.load(name)
    except (OSError, KeyError, ValueError) as err:  # WorldFileError is a ValueError
        raise ConfigError(f"world {name!r}: {' '.join(str(err).split())}; known worlds are "
                          f"{rnql_envs.available_worlds()}") from None
    missing = [s for s in _TEST_STARTS[cfg.task] if s not in world.starts]
    if missing:
        raise ConfigError(f"world {name!r}: a {cfg.task} cell is tested from the starts {_TEST_STARTS[cfg.task]}, and "
                          f"this world has no {missing} (its starts: {sorted(world.starts)})")


def _test(task_name: str, net, cfg, test_steps: int) -> dict:
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.behaviours import TASKS, StallDetector, make_check_env

    task = TASKS[task_name]
    world = cfg.world or task.default_world
    policy = GreedyQPolicy(net)
    outcomes = {}
    for start in _TEST_STARTS[task_name]:
        env = make_check_env(task, world, start=start)
        stall = StallDetector()
        stalled = []

        def until(info, stall=stall, stalled=stalled):
            if task_name == "avoidance" and stall(info):
                stalled.append(True)
                return True
            return False

        from torchrl_rnql.evaluation import greedy_rollout

        r = greedy_rollout(env, policy, max_steps=test_steps, until=until)
        if r.info.get("collision"):
            outcome = "collision"
        elif stalled:
            outcome = "stall"
        elif task_name == "avoidance":
            outcome = "reached"  # the step cap without collision or stall
        else:
            outcome = "reached" if r.terminated else "cap"
        outcomes[start] = {"outcome": outcome, "steps": r.steps}
    return outcomes


def make_units(cells: list[Cell], learners_per_unit: Optional[int] = None) -> list[list[Cell]]:
    """Group the cells of each grid point (they differ in their seeds only) into work units of at most
    ``learners_per_unit`` cells (default: every seed of the grid point in one unit)."""
    groups: dict[str, list[Cell]] = {}
    for cell in cells:
        point = {k: v for k, v in cell["config"].items() if k != "seed"}
        groups.setdefault(cell_key(point), []).append(cell)
    size = learners_per_unit or max((len(g) for g in groups.values()), default=1)
    return [g[i:i + size] for g in groups.values() for i in range(0, len(g), size)]


def _record(cell: Cell, result, cfg, wall_s: float) -> dict:
    tests = _test(cfg.task, result.net, cfg, cell.get("test_steps") or cfg.success_steps)
    return {"key": cell["key"], "config": cell["config"], "converged": result.converged,
            "train_steps": result.train_steps, "train_time_s": result.train_time_s,
            "collisions": result.collisions, "wall_s": wall_s, "tests": tests}


def run_cells(cells: list[Cell], root: str) -> list[dict]:
    """Train and test the cells of one work unit; returns one record per cell.

    Cells that differ in their seeds only train as one batch of learners
    (:func:`~torchrl_rnql.experiments.batched_training.train_batch`, forgetting < 1 included); others (or
    a batch whose start fails) train one after another, each a batch of one
    (:func:`~torchrl_rnql.experiments.training.train`).
    """
    import time

    import torch

    from torchrl_rnql.experiments.batched_training import check_batchable, train_batch
    from torchrl_rnql.experiments.config import ConfigError, make_config
    from torchrl_rnql.experiments.training import train

    torch.set_num_threads(1)
    cfgs = [make_config(**cell["config"]) for cell in cells]
    modules = pathlib.Path(root) / "modules" / hashlib.sha1(cells[0]["key"].encode()).hexdigest()[:12]
    if cells:
        try:
            check_batchable(cfgs)
            t0 = time.perf_counter()
            results = train_batch(cfgs, modules, overwrite=True)  # the sweep owns its module folders
            wall = (time.perf_counter() - t0) / len(cells)
            return [_record(cell, result, cfg, wall) for cell, result, cfg in zip(cells, results, cfgs)]
        except (ConfigError, ValueError):
            pass  # not batchable, or one learner's start failed: train them one by one below
    records = []
    for cell, cfg in zip(cells, cfgs):
        t0 = time.perf_counter()
        try:
            result = train(cfg, modules, overwrite=True)
        except ValueError as err:  # a start that cannot be made (e.g. the original OS-ELM start) is a result
            records.append({"key": cell["key"], "config": cell["config"], "converged": False, "error": str(err),
                            "train_steps": 0, "wall_s": time.perf_counter() - t0, "tests": {}})
            continue
        records.append(_record(cell, result, cfg, time.perf_counter() - t0))
    return records


_RECORD_KEYS = ("key", "config", "converged", "train_steps", "tests")


def read_results(path) -> dict[str, dict]:
    """The finished cells of ``results.jsonl`` by key. A line that is not a complete JSON record (a
    killed sweep's torn line, garbage) or not a cell's record (an object without ``key``, ``config``,
    ``converged``, ``train_steps`` and ``tests``) is skipped with a warning naming the file and the
    line: that cell runs again."""
    import warnings

    from torchrl_rnql.experiments.jsonlines import read_records

    done = {}
    for number, record in read_records(path, numbered=True):
        if not (isinstance(record, dict) and all(k in record for k in _RECORD_KEYS)
                and isinstance(record["key"], str) and isinstance(record["config"], dict)
                and isinstance(record["tests"], dict)):
            warnings.warn(f"{path}: line {number} is not a sweep cell's record (a JSON object with "
                          f"{', '.join(_RECORD_KEYS)}); skipped, its cell runs again", RuntimeWarning, stacklevel=2)
            continue
        done.setdefault(record["key"], record)
    return done


SPEC_FILE = "sweep.json"
"""The sweep's spec in its ``--out`` (grid, seeds, base, test_steps): what ``resume`` checks."""


def _spec_record(spec: SweepSpec) -> dict:
    return {"grid": spec.grid, "seeds": list(spec.seeds), "base": spec.base, "test_steps": spec.test_steps}


def _check_resume(spec: SweepSpec, out: pathlib.Path) -> None:
    """ConfigError naming the first option whose value differs from the recorded sweep's, where it
    changes what an existing record means: the base options and test_steps (a resume may add grid
    values or seeds: the records of the cells they share are reused)."""
    from torchrl_rnql.experiments.config import ConfigError

    path = out / SPEC_FILE
    if not path.is_file():
        return  # a sweep of an older version (records only): their keys are their full options
    try:
        old = json.loads(path.read_bytes())
        if not isinstance(old, dict):
            raise ValueError("not a JSON object")
    except ValueError as err:
        raise ConfigError(f"{path}: not a sweep spec ({err}); pass --overwrite to start this --out afresh") from None
    new = _spec_record(spec)
    if old.get("test_steps") != new["test_steps"]:
        raise ConfigError(f"--resume: the sweep in {out} was run with --test_steps {old.get('test_steps')!r}, "
                          f"not {new['test_steps']!r}; use another --out, or --overwrite")
    base = old.get("base") or {}
    for name in sorted(set(base) | set(new["base"])):
        if base.get(name) != new["base"].get(name):
            raise ConfigError(f"--resume: the sweep in {out} was run with --base {name}={base.get(name)!r}, not "
                              f"{new['base'].get(name)!r}; use another --out, or --overwrite")


def _prepare_out(spec: SweepSpec, out: pathlib.Path, resume: bool, overwrite: bool) -> None:
    """Never overwrite another run's records: a used ``out`` needs ``resume`` or ``overwrite``."""
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes
    from torchrl_rnql.experiments.config import ConfigError

    if resume and overwrite:
        raise ConfigError("--resume and --overwrite: choose one")
    results = out / "results.jsonl"
    used = (results.is_file() and results.stat().st_size > 0) or (out / SPEC_FILE).exists()
    if used and not (resume or overwrite):
        raise ConfigError(f"--out {out} holds another sweep's records (results.jsonl); continue it with --resume, "
                          "or pass --overwrite to replace them, or choose another --out")
    if used and resume:
        _check_resume(spec, out)
    out.mkdir(parents=True, exist_ok=True)
    if used and overwrite:  # one rename: the old records are whole until the empty file replaces them
        atomic_write_bytes(results, lambda f: None)
    blob = (json.dumps(_spec_record(spec), sort_keys=True, indent=1) + "\n").encode()
    atomic_write_bytes(out / SPEC_FILE, lambda f: f.write(blob))


def run_sweep(spec: SweepSpec, out="outputs/sweep", *, backend: str = "ray", address: Optional[str] = None,
              workers: Optional[int] = None, learners_per_unit: Optional[int] = None, progress: bool = True,
              log: Callable[[str], Any] = print, resume: bool = False, overwrite: bool = False) -> list[dict]:
    """Run every cell of ``spec`` not already in ``<out>/results.jsonl``; return all the records.

    An ``out`` that holds a sweep's records is refused (ConfigError) unless ``resume`` (continue it:
    its base options and test_steps must be ``spec``'s, ConfigError naming the first that differs) or
    ``overwrite`` (its records are replaced, in one rename, by an empty file first)."""
    import os

    from tqdm.auto import tqdm

    from torchrl_rnql.experiments.jsonlines import append_record

    if backend not in ("ray", "local"):
        raise ValueError(f"backend must be 'ray' or 'local', got {backend!r}")
    if learners_per_unit is not None and learners_per_unit < 1:
        raise ValueError(f"learners_per_unit must be >= 1, got {learners_per_unit}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    out = pathlib.Path(out)
    results_path = out / "results.jsonl"
    cells = make_cells(spec)
    _prepare_out(spec, out, resume, overwrite)
    done = read_results(results_path)
    todo = [c for c in cells if c["key"] not in done]
    units = make_units(todo, learners_per_unit)
    log(f"{len(cells)} cells, {len(cells) - len(todo)} already done, {len(units)} work units on {backend}")
    workers = workers or os.cpu_count() or 1
    bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc="sweep", disable=not progress)
    try:
        for records in _execute(units, str(out), backend, address, workers):
            for record in records:
                append_record(results_path, record)  # one atomic line each (experiments.jsonlines)
                done[record["key"]] = record
            bar.update(len(records))
    finally:
        bar.close()
    log(f"wrote {results_path}")
    return [done[c["key"]] for c in cells]


def _execute(units: list[list[Cell]], root: str, backend: str, address: Optional[str],
             workers: int) -> Iterable[list[dict]]:
    if not units:
        return
    if backend == "local":
        import concurrent.futures as futures

        from torchrl_rnql.experiments.signals import worker_pool

        with worker_pool(workers) as pool:  # workers die with the driver, and stop when it is interrupted
            for done in futures.as_completed([pool.submit(run_cells, unit, root) for unit in units]):
                yield done.result()
        return
    try:
        import ray
    except ImportError:
        raise ImportError("the ray backend needs Ray: pip install 'torchrl-rnql[ray]', or use --backend local") from None
    import signal
    import threading

    from torchrl_rnql.experiments.signals import SIGNALS

    started = not ray.is_initialized()
    if started:
        main = threading.current_thread() is threading.main_thread()
        handlers = {s: signal.getsignal(s) for s in SIGNALS} if main else {}
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        for s, handler in handlers.items():  # ray.init installs its own SIGTERM handler: keep the command's
            if handler is not None:
                signal.signal(s, handler)
    try:
        remote = ray.remote(num_cpus=1)(run_cells)
        pending = [remote.remote(unit, root) for unit in units]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------------------ reading
def _success(record: dict) -> bool:
    """A cell succeeds when its training met the stop rule and every test run reached (no collision,
    no stall, no cap)."""
    tests = record.get("tests") or {}
    return bool(record["converged"]) and bool(tests) and all(t["outcome"] == "reached" for t in tests.values())


def success_table(records: list[dict], param: str) -> str:
    """Per value of ``param``: cells, converged, every test reached, and the test outcomes counted."""
    by_value: dict[Any, list[dict]] = {}
    for r in records:
        by_value.setdefault(json.dumps(r["config"].get(param)), []).append(r)
    lines = [f"| {param} | cells | converged | success (converged, every test reached) "
             "| test runs: reached / collision / stall / cap |", "|---|---|---|---|---|"]
    for value in sorted(by_value, key=lambda v: (isinstance(json.loads(v), str), json.loads(v))):
        rows = by_value[value]
        outcomes = [t["outcome"] for r in rows for t in (r.get("tests") or {}).values()]
        counts = " / ".join(str(outcomes.count(o)) for o in ("reached", "collision", "stall", "cap"))
        lines.append(f"| {json.loads(value)} | {len(rows)} | {sum(r['converged'] for r in rows)} | "
                     f"{sum(map(_success, rows))} | {counts} |")
    return "\n".join(lines)


def plot_success(records: list[dict], param: str, path) -> pathlib.Path:
    """Success rate against ``param``, with the spread over seeds (a 95% Wilson interval), and the
    per-seed outcomes as points; written atomically to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    by_value: dict[Any, list[dict]] = {}
    for r in records:
        by_value.setdefault(r["config"].get(param), []).append(r)
    values = sorted(by_value)
    xs = np.arange(len(values))
    rate, lo, hi = [], [], []
    for v in values:
        n, k = len(by_value[v]), sum(map(_success, by_value[v]))
        p, z = k / n, 1.96
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        rate.append(p)
        lo.append(max(0.0, centre - half))
        hi.append(min(1.0, centre + half))
    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    ax.fill_between(xs, lo, hi, alpha=0.25, label="95% interval over seeds")
    ax.plot(xs, rate, "o-", label="success rate")
    rng = np.random.default_rng(0)
    for x, v in zip(xs, values):
        per_seed = [float(_success(r)) for r in by_value[v]]
        ax.scatter(x + rng.uniform(-0.08, 0.08, len(per_seed)), per_seed, s=12, color="k", alpha=0.5,
                   label="one seed" if x == 0 else None)
    ax.set_xticks(xs, [str(v) for v in values])
    ax.set_xlabel(param)
    ax.set_ylabel("success (stop rule met, every test reached)")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = pathlib.Path(path)
    atomic_write_bytes(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    plt.close(fig)
    return path
