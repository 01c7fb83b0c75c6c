"""The paper's whole evaluation in one call (``rnql-reproduce``): trials, navigation, figures, results page.

Everything a run writes goes under its run directory ``out``::

    out/trials.jsonl        one JSON record per trial (written as the trials finish)
    out/checkpoints/        every trial's module, <algo>/<run_name>.pt
    out/navigation.json     the combined-navigation runs
    out/run.json            the protocol, the wall time, the command and the git commit of the run
    out/results.md          the results page (``page`` puts it elsewhere) ...
    out/figures/            ... and its figures, beside it

A maintainer regenerates the documentation's page with ``rnql-reproduce --page docs/results.md``, or
re-renders it from a finished run's records with ``--from-trials``.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from pathlib import Path
from typing import Callable, Optional

from torchrl_rnql.experiments.protocol import QUICK, Protocol, run_protocol

__all__ = ["reproduce"]


def _write_json(path: Path, data) -> None:
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    atomic_write_bytes(path, lambda f: f.write(json.dumps(data).encode("utf-8")))


def _read_run(out: Path):
    """The records of a finished run in ``out``: ``(run.json, trial records, navigation rows)``."""
    missing = [name for name in ("run.json", "trials.jsonl", "navigation.json") if not (out / name).is_file()]
    if missing:
        raise FileNotFoundError(f"--from-trials: no finished run in {out} (missing {', '.join(missing)}); "
                                "run without --from-trials first, or pass that run's --out")
    record = json.loads((out / "run.json").read_text())
    results = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines() if line.strip()]
    results.sort(key=lambda r: (r["kind"], r["algo"], r["seed"]))
    nav_rows = json.loads((out / "navigation.json").read_text())
    return record, results, nav_rows


def reproduce(*, quick: bool = False, trials: int | None = None, workers: int | None = None,
              out: str | Path = "outputs/reproduce", page: str | Path | None = None, from_trials: bool = False,
              command: str = "rnql-reproduce", log: Callable[[str], object] = print,
              protocol: Optional[Protocol] = None) -> Path:
    """Run the paper's evaluation (Tables 2-5, combined navigation, Figs. 5-17) and write its results page.

    Args:
        quick: few trials and small caps (:data:`~torchrl_rnql.experiments.protocol.QUICK`), a smoke test.
        trials: trials per algorithm (default: the protocol's, 20; quick: 2).
        workers: worker processes (default: one per core).
        out: the run directory; every file of the run goes under it (see the module docs).
        page: where the results page goes (default ``<out>/results.md``); its figures go to
            ``<page's folder>/figures/``.
        from_trials: train nothing: re-render the page and figures from the run already in ``out``.
        command: the command recorded on the page and in ``run.json``.
        log: receives one line per thing written.
        protocol: the budgets (default: :class:`~torchrl_rnql.experiments.protocol.Protocol`, or
            ``QUICK`` with ``quick``); ``trials`` overrides its ``trials``.

    Returns:
        The path of the results page.
    """
    from torchrl_rnql.experiments.report.figures import make_figures
    from torchrl_rnql.experiments.report.page import environment_record, git_commit, write_results

    out = Path(out)
    page = Path(page) if page is not None else out / "results.md"
    fig_dir = page.parent / "figures"
    t0 = time.perf_counter()
    if from_trials:
        if quick or trials is not None or protocol is not None:
            raise ValueError("from_trials re-renders a finished run with its own protocol: "
                             "quick, trials and protocol do not apply")
        record, results, nav_rows = _read_run(out)
        proto = Protocol(**record["protocol"])
        figures = make_figures(results, nav_rows, proto, fig_dir, root=out)
        wall, command = record["wall_s"], record["command"]
        run_commit = record.get("commit", "unknown")
    else:
        proto = dataclasses.replace(protocol if protocol is not None else (QUICK if quick else Protocol()))
        if trials is not None:
            if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
                raise ValueError(f"trials must be an int >= 1, got {trials!r}")
            proto.trials = trials
        workers = (os.cpu_count() or 1) if workers is None else workers
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        run_commit = git_commit()
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "trials.jsonl", "w") as records:
            # one pool: each (kind, algo)'s seeds train as one batch, then the trials' greedy tests
            # and the navigation runs spread over the workers (protocol.run_protocol)
            results, nav_rows = run_protocol(proto, out, workers, records)
        log(f"wrote {out / 'trials.jsonl'} ({len(results)} trials) and their modules in {out / 'checkpoints'}")
        _write_json(out / "navigation.json", nav_rows)
        log(f"wrote {out / 'navigation.json'} ({len(nav_rows)} navigation runs)")
        figures = make_figures(results, nav_rows, proto, fig_dir, root=out)
        wall = time.perf_counter() - t0
        _write_json(out / "run.json", dict(protocol=dataclasses.asdict(proto), wall_s=wall, command=command.strip(),
                                           commit=run_commit))
        log(f"wrote {out / 'run.json'}")
    log(f"wrote {len(figures)} figures in {fig_dir}")
    fig_rel = pathlib.PurePath(os.path.relpath(fig_dir, page.parent)).as_posix()
    write_results(page, results, nav_rows, proto, command=command.strip(), wall_s=wall,
                  env=dict(environment_record(), run_commit=run_commit), figures=figures, fig_rel=fig_rel)
    log(f"wrote {page} ({wall / 60:.1f} min of wall time{' when the trials ran' if from_trials else ''})")
    return page
