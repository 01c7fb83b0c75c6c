"""The initialisation ablation as a sensitivity study: LSQI vs the original OS-ELM start over L x N0.

For every number of hidden nodes ``L`` in :data:`HIDDEN` and initial chunk ``N0 = m L`` for ``m`` in
:data:`MULTIPLES`, both starts train the reproduction's per-action RNQL (``rnql-pa`` and
``rnql-pa-original``, with their tuned options, docs/results.md) on the avoidance task for the
reported seeds, each cell's seeds as one batch of learners
(:func:`~torchrl_rnql.experiments.protocol.train_trial_batch`). A record per trial goes to a JSON
lines file; docs/results.md renders the table of converged trials per cell::

    python scripts/sensitivity.py --out outputs/sensitivity --records docs/results/sensitivity.jsonl
"""
from __future__ import annotations

import concurrent.futures as futures
import json
import pathlib
from typing import Any, Callable, Optional

__all__ = ["HIDDEN", "INITS", "MULTIPLES", "cells", "run_sensitivity"]

HIDDEN = [10, 20, 50, 100]
MULTIPLES = [0.5, 1, 2, 5]
INITS = {"lsqi": "rnql-pa", "original": "rnql-pa-original"}
"""Each start and the reproduction's algorithm that uses it."""
_KEEP = ("seed", "converged", "train_steps", "failure", "collisions")


def cells(hidden=HIDDEN, multiples=MULTIPLES) -> list[tuple[str, int, int]]:
    """Every ``(init, L, N0)`` of the study, N0 rounded to an int (at least 1)."""
    return [(init, L, max(1, int(round(m * L)))) for L in hidden for m in multiples for init in INITS]


def _run_cell(init: str, L: int, N0: int, seeds: list[int], proto, root: str) -> list[dict]:
    from torchrl_rnql.experiments.protocol import train_trial_batch

    cell_root = pathlib.Path(root) / f"{init}_L{L}_N{N0}"
    records = train_trial_batch("avoidance", INITS[init], seeds, proto, str(cell_root),
                                overrides={"num_hidden": L, "init_samples": N0})
    return [dict(init=init, num_hidden=L, init_samples=N0, **{k: r[k] for k in _KEEP}) for r in records]


def run_sensitivity(records_path, *, out="outputs/sensitivity", seeds=None, workers: Optional[int] = None,
                    hidden=HIDDEN, multiples=MULTIPLES, proto=None, progress: bool = True,
                    log: Callable[[str], Any] = print) -> list[dict]:
    """Train every cell not already in ``records_path`` (JSON lines, appended as cells finish); all records."""
    import os

    from tqdm.auto import tqdm

    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes
    from torchrl_rnql.experiments.jsonlines import append_record, read_records
    from torchrl_rnql.experiments.protocol import Protocol
    from torchrl_rnql.experiments.signals import worker_pool

    proto = proto or Protocol()
    seeds = list(range(proto.trials)) if seeds is None else list(seeds)
    records_path = pathlib.Path(records_path)
    records_path.parent.mkdir(parents=True, exist_ok=True)
    done = read_records(records_path)  # a torn line of a killed run is skipped (experiments.jsonlines)
    finished = {(r["init"], r["num_hidden"], r["init_samples"]) for r in done}
    todo = [c for c in cells(hidden, multiples) if c not in finished]
    log(f"{len(cells(hidden, multiples))} cells x {len(seeds)} seeds, {len(todo)} cells to run")
    workers = workers or os.cpu_count() or 1
    with worker_pool(workers) as pool, tqdm(total=len(todo), desc="cells", disable=not progress) as bar:
        jobs = [pool.submit(_run_cell, *c, seeds, proto, str(out)) for c in todo]
        for job in futures.as_completed(jobs):
            for record in job.result():
                append_record(records_path, record)  # one atomic line each: the file is never rewritten mid-run
                done.append(record)
            bar.update(1)
    done.sort(key=lambda r: (r["num_hidden"], r["init_samples"], r["init"], r["seed"]))
    blob = "".join(json.dumps(r) + "\n" for r in done).encode()
    atomic_write_bytes(records_path, lambda f: f.write(blob))  # sorted, in one rename: whole old or whole new
    log(f"wrote {records_path} ({len(done)} trials)")
    return done
