"""The suite's run records: one JSON object per run (a task, an algorithm, a seed), in a JSON Lines file.

Each record is appended as one line (:func:`torchrl_rnql.experiments.jsonlines.append_record`: one
``write`` with ``O_APPEND``, then ``fsync``), so the suite runs in pieces, even as parallel processes
appending to the same file, without a lock; a torn last line of a killed run is skipped on read with
a warning. A run is known by :func:`key`; a file holding a run twice (two processes ran it at once)
reads as its first record.
"""
from __future__ import annotations

import statistics

import contextlib
import pathlib
import sys

SCHEMA = ("task", "algo", "seed", "solved", "frames_to_solve", "final_greedy_return", "threshold", "wall_s", "curve")
"""The fields every run record has (a record also has ``budget`` and ``meta`` and its task's extras)."""


class BenchError(ValueError):
    """Bad input to the bench (a record file, an option, the tuning records): the CLI's one-line error."""


def key(record: dict) -> tuple:
    """``(task, algo, seed)`` of a v1 record; a v2 record (``protocol == "v2"``) adds ``"v2"`` or
    ``"v2-alone"`` (its ``alone``), so a seed's v1, v2 batched and v2 alone runs are three runs; a v1
    robot run trained alone (``alone``) adds ``"alone"``."""
    return run_key(record["task"], record["algo"], record["seed"], record.get("protocol", "v1"),
                   bool(record.get("alone")))


def run_key(task, algo, seed, protocol: str = "v1", alone: bool = False) -> tuple:
    """The :func:`key` of the record a run of ``(task, algo, seed)`` under ``protocol`` will write."""
    base = task, algo, int(seed)
    if protocol != "v2":
        return base + ("alone",) if alone else base
    return base + ("v2-alone" if alone else "v2",)


def record(task, algo, seed, *, solved, frames_to_solve, final, threshold, wall_s, curve, budget, **extra) -> dict:
    """One run's record: the :data:`SCHEMA` fields, typed, then ``budget`` and ``extra``."""
    return dict(task=task, algo=algo, seed=int(seed), solved=bool(solved),
                frames_to_solve=None if frames_to_solve is None else int(frames_to_solve),
                final_greedy_return=None if final is None else float(final), threshold=float(threshold),
                wall_s=round(float(wall_s), 3), curve=[[int(f), float(v)] for f, v in curve], budget=int(budget),
                **extra)


def curve_metrics(curve, threshold) -> dict:
    """The v2 learning-curve metrics of one run (``protocol_v2``'s definitions; every runner's).

    ``curve``: the in-training evaluations ``(frame, greedy mean)`` in frame order. Returns
    ``frames_to_threshold`` (the frame of the first evaluation >= ``threshold``, else None), ``auc``
    (the mean of the greedy means of all the evaluations) and ``stays_solved`` (the share of the
    evaluations strictly after the first hit that are still >= ``threshold``; None if never hit or
    if the first hit is the last evaluation). ValueError on an empty curve (no evaluation: no metric).
    """
    curve = [(int(f), float(v)) for f, v in curve]
    if not curve:
        raise ValueError("curve_metrics: an empty curve (no in-training evaluation) has no metrics")
    hit = next((i for i, (_, v) in enumerate(curve) if v >= threshold), None)
    after = [] if hit is None else [v for _, v in curve[hit + 1:]]
    return dict(frames_to_threshold=None if hit is None else curve[hit][0],
                auc=sum(v for _, v in curve) / len(curve),
                stays_solved=sum(v >= threshold for v in after) / len(after) if after else None)


def v2_record(task, algo, seed, *, curve, final_score, threshold, wall_s, budget, frames, alone: bool,
              batch=None, **extra) -> dict:
    """A suite v2 run's record: :func:`record`'s fields with their v1 meanings (``frames_to_solve``: the
    first in-training evaluation at the threshold, ``final_greedy_return``: the last one), but ``solved``
    = ``final_score`` >= ``threshold``; then ``protocol="v2"``, ``final_score``, :func:`curve_metrics`,
    ``alone`` (a run of one: a batch of one, a per-seed run or a peer), ``batch`` (batched runs:
    ``seeds``, ``n``, the batch's training ``wall_s``) and ``batched_wall_per_run_s`` (the batch's
    training wall over its ``n`` runs; ``wall_s`` for a run alone). ``wall_s``: training only."""
    none = dict(frames_to_threshold=None, auc=None, stays_solved=None)  # an error before the first evaluation
    m = curve_metrics(curve, threshold) if curve else none
    per_run = wall_s if batch is None else batch["wall_s"] / batch["n"]
    return record(task, algo, seed, solved=final_score >= threshold, frames_to_solve=m["frames_to_threshold"],
                  final=curve[-1][1] if curve else None, threshold=threshold, wall_s=wall_s, curve=curve,
                  budget=budget, frames=int(frames), protocol="v2", final_score=float(final_score), **m, alone=bool(alone),
                  batch=batch, batched_wall_per_run_s=round(float(per_run), 3), **extra)


def load_records(path) -> list[dict]:
    """The runs of ``path`` in file order, each once (its first record, but a record :func:`cut_by_another`
    gives way to a later one of the same run); [] if there is no file. BenchError if a line is not a run record."""
    from torchrl_rnql.experiments.jsonlines import read_records

    path = pathlib.Path(path)
    if path.is_dir():
        raise BenchError(f"{path}: a folder, not a record file")
    out, at = [], {}
    for number, r in read_records(path, numbered=True):  # a torn line: skipped with a warning naming it
        if not (isinstance(r, dict) and {"task", "algo", "seed"} <= set(r)):
            raise BenchError(f"{path}: line {number} is not a run record (a JSON object with task, algo and seed)")
        k = key(r)
        if k not in at:
            at[k] = len(out)
            out.append(r)
        elif cut_by_another(out[at[k]]):  # its rerun takes its place
            out[at[k]] = r
    return out


def cut_by_another(r: dict) -> bool:
    """Whether the record ``r`` is a batched learner's that ended short of its budget because *another*
    learner of its batch diverged (before a diverged learner stopped alone, one ended the whole batch): such
    a record is run again, not counted as done. Its error names the batch's learners by index."""
    import re

    seeds = (r.get("batch") or {}).get("seeds")
    m = re.search(r"learners \[([\d, ]+)\]", r.get("error") or "")
    if not seeds or not m or r.get("frames", 0) >= r.get("budget", 0) or r.get("alone"):
        return False
    return r["seed"] not in {seeds[int(i)] for i in m.group(1).split(",") if int(i) < len(seeds)}


def append_records(path, new: list[dict]) -> list[dict]:
    """Append the runs of ``new`` that ``path`` does not hold yet (read again first), one line each;
    return all the runs of ``path``. A record :func:`cut_by_another` does not count as held: its rerun is
    appended beside it (the report counts the one that trained its whole budget)."""
    from torchrl_rnql.experiments.jsonlines import append_record

    seen = {key(r) for r in load_records(path) if not cut_by_another(r)}  # a cut record gives way to its rerun
    for r in new:
        if key(r) not in seen:  # a run already there (or twice in new) is kept once, the first
            seen.add(key(r))
            append_record(path, r)
    return load_records(path)


def drop_records(path, algos, tasks=None, protocol=None) -> list[dict]:
    """Remove every record of ``algos`` (on ``tasks`` only, if given; of ``protocol``, ``"v1"`` or ``"v2"``, only,
    if given) from ``path``, rewritten atomically: a changed algorithm is run again rather than mixed with
    its old records (they stay in the repository's history). Not while another process appends to ``path``."""
    import json

    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    def goes(r):
        return (r["algo"] in algos and (not tasks or r["task"] in tasks)
                and (protocol is None or r.get("protocol", "v1") == protocol))

    # every line, not load_records' view: a record it hides (cut short, then run again) stays in the file
    from torchrl_rnql.experiments.jsonlines import read_records

    load_records(path)  # BenchError, before anything is written, if a line is not a run record
    keep = [r for r in read_records(pathlib.Path(path)) if not goes(r)]
    atomic_write_bytes(pathlib.Path(path), lambda f: f.write("".join(json.dumps(r) + "\n" for r in keep).encode()))
    return keep


def speed_reference(repeats: int = 5) -> float:
    """Seconds of one fixed single-threaded workload on this machine now (the median of ``repeats``): a
    Python loop and small float64 torch products, the two costs of a learner's step. Stored in each
    record's ``meta.speed_ref_s``, it tells how fast the machine ran when the record's wall time was
    measured: a shared machine runs at different speeds on different days (docs/benchmarks.md)."""
    import time

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a = torch.linspace(-1, 1, 64 * 64, dtype=torch.float64).reshape(64, 64) / 64
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            x = 0.0
            for i in range(20_000):
                x += i * 0.5
            m = a
            for _ in range(200):
                m = torch.tanh(m @ a)
            times.append(time.perf_counter() - t0)
        return round(statistics.median(times), 5)
    finally:
        torch.set_num_threads(threads)


def meta(argv=None) -> dict:
    """The command, the machine and the commit of a run (stored in each record; the report lists them).

    The commit is the checkout's that holds this package (``-dirty`` with uncommitted changes to tracked
    files); an installed wheel records its version instead."""
    import os
    import platform
    import subprocess
    from importlib import metadata

    package = pathlib.Path(__file__).resolve().parents[1]

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=package, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    if git("rev-parse", "--show-toplevel") == str(package.parent):  # a checkout, not site-packages
        commit = git("rev-parse", "HEAD") + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    else:
        try:
            commit = f"torchrl-rnql {metadata.version('torchrl-rnql')} (installed)"
        except metadata.PackageNotFoundError:
            commit = "unknown"
    cpu = platform.processor() or ""
    with contextlib.suppress(OSError):
        cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), cpu)
    argv = sys.argv[1:] if argv is None else list(argv)
    return dict(command=" ".join(["rnql-bench", *argv]), commit=commit, speed_ref_s=speed_reference(),
                machine=f"{cpu}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
                        f"Python {platform.python_version()}")
