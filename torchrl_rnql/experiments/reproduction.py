"""The paper's whole evaluation in one call (``rnql-reproduce``): trials, navigation, figures, results page.

A run writes, under its run directory ``out``::

    out/trials.jsonl        one JSON record per trial (written as the trials finish)
    out/checkpoints/        every trial's module, <algo>/<run_name>.pt
    out/navigation.json     the combined-navigation runs
    out/run.json            the run's provenance and every unit's configuration (report.records.run_record)

and, beside its results page ``page`` (default ``out/results.md``)::

    <page>.md               the results page, rendered from the records folder alone ...
    <page>/                 ... the records folder: run.json, trials.jsonl (compact), navigation.json
    figures/                the figures (report.figures)

A maintainer regenerates the documentation with ``rnql-reproduce --page docs/results.md`` (records
in docs/results/, to be committed) and re-renders the page, byte for byte, from the committed records
with ``rnql-reproduce --from_trials --out docs/results --page docs/results.md`` (figures that need the
trials' modules are re-drawn only where the modules are, e.g. ``--out outputs/reproduce``).
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Callable, Optional

from torchrl_rnql.experiments.protocol import QUICK, Protocol, run_protocol

__all__ = ["records_folder", "render_from_records", "reproduce"]


def records_folder(page) -> Path:
    """The records folder of a results page: ``docs/results/`` for ``docs/results.md``."""
    return Path(page).with_suffix("")


def render_from_records(page, *, tuning=None) -> str:
    """The text of the results page ``page`` rendered from its records folder alone (nothing written):
    what ``--from_trials`` writes, and what a committed page must equal."""
    from torchrl_rnql.experiments.report.figures import plan_figures
    from torchrl_rnql.experiments.report.page import render_page
    from torchrl_rnql.experiments.report.records import read_records

    page = Path(page)
    rec = read_records(records_folder(page), tuning_file=tuning)
    plan = [(f["name"], f["caption"]) for f in plan_figures(rec.trials, rec.navigation)]
    return render_page(rec, figures=plan, fig_rel="figures", records_rel=records_folder(page).name)


def _write_json(path: Path, data) -> None:
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    atomic_write_bytes(path, lambda f: f.write(json.dumps(data).encode("utf-8")))


PROTOCOL_FILE = "protocol.json"
"""A run's protocol, written in its ``out`` as it starts: what ``resume`` checks."""


def read_trials(path, *, strict: bool) -> list[dict]:
    """The trial records of a ``trials.jsonl``. A line that is not JSON, or not a trial's record (an
    object with ``report.records.TRIAL_KEYS``), names the file and the line: a warning and skipped (``strict``
    false: a resume runs that trial again), or ConfigError (``strict``: a page is never rendered
    from a partial record)."""
    import warnings

    from torchrl_rnql.experiments.config import ConfigError
    from torchrl_rnql.experiments.jsonlines import read_records
    from torchrl_rnql.experiments.report.records import TRIAL_KEYS

    with warnings.catch_warnings(record=True) as torn:
        warnings.simplefilter("always")
        numbered = read_records(path, numbered=True)
    problems = [str(w.message) for w in torn]
    trials = []
    for number, r in numbered:
        if isinstance(r, dict) and all(k in r for k in TRIAL_KEYS):
            trials.append(r)
        else:
            problems.append(f"{path}: line {number} is not a trial's record (a JSON object with "
                            f"{', '.join(TRIAL_KEYS)})")
    if problems and strict:
        raise ConfigError(problems[0])
    for problem in problems:
        warnings.warn(problem + "; skipped, the trial runs again", RuntimeWarning, stacklevel=2)
    return trials


def _prepare_run(out: Path, proto: Protocol, resume: bool, overwrite: bool, log) -> list[dict]:
    """Make ``out`` ready for a run; the trials finished before (a resume), else []."""
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes
    from torchrl_rnql.experiments.config import ConfigError

    if resume and overwrite:
        raise ConfigError("--resume and --overwrite: choose one")
    trials_path = out / "trials.jsonl"
    used = [name for name in (PROTOCOL_FILE, "trials.jsonl", "run.json", "navigation.json") if (out / name).exists()]
    if used and not (resume or overwrite):
        raise ConfigError(f"--out {out} holds another run's records ({', '.join(used)}); continue an interrupted "
                          "run with --resume, or pass --overwrite to replace them, or choose another --out")
    if resume and not used:
        raise ConfigError(f"--resume: no run to continue in {out} ({PROTOCOL_FILE} and trials.jsonl are missing)")
    new = json.loads(json.dumps(dataclasses.asdict(proto)))
    finished: list[dict] = []
    if resume:
        try:
            old = json.loads((out / PROTOCOL_FILE).read_bytes())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except FileNotFoundError:
            raise ConfigError(f"--resume: {out / PROTOCOL_FILE} is missing: the run's protocol is unknown; "
                              "pass --overwrite to start again") from None
        except ValueError as err:
            raise ConfigError(f"--resume: {out / PROTOCOL_FILE}: not a protocol record ({err}); "
                              "pass --overwrite to start again") from None
        differ = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
        if differ:
            k = differ[0]
            raise ConfigError(f"--resume: the run in {out} has protocol {k}={old.get(k)!r}, not {new.get(k)!r} "
                              f"(--quick and --trials must be the run's)")
        finished = read_trials(trials_path, strict=False)
        log(f"resuming the run in {out}: {len(finished)} trials finished")
    out.mkdir(parents=True, exist_ok=True)
    if overwrite and used:
        # the finished run's page records go first, so that a kill mid-way leaves no finished-looking
        # run over emptied trials; the trials go in one rename (whole, or replaced by an empty file)
        for name in ("run.json", "navigation.json"):
            (out / name).unlink(missing_ok=True)
        atomic_write_bytes(trials_path, lambda f: None)
    blob = (json.dumps(new, sort_keys=True, indent=1) + "\n").encode()
    atomic_write_bytes(out / PROTOCOL_FILE, lambda f: f.write(blob))
    if not resume:  # the run's trials file exists from its start (an empty run reads as one)
        atomic_write_bytes(trials_path, lambda f: None)
    return finished


def reproduce(*, quick: bool = False, trials: int | None = None, workers: int | None = None,
              out: str | Path = "outputs/reproduce", page: str | Path | None = None, from_trials: bool = False,
              command: str = "rnql-reproduce", log: Callable[[str], object] = print,
              protocol: Optional[Protocol] = None, tuning: str | Path | None = None,
              readme: str | Path | None = None, resume: bool = False, overwrite: bool = False) -> Path:
    """Run the paper's evaluation (Tables 2-5, combined navigation, Figs. 5-17) and write its results page.

    Args:
        quick: few trials and small caps (:data:`~torchrl_rnql.experiments.protocol.QUICK`), a smoke
            test; the page says so and judges no claim.
        trials: trials per algorithm (default: the protocol's, 20; quick: 2).
        workers: worker processes (default: one per core).
        out: the run directory (see the module docs); with ``from_trials``, the folder of the records
            to re-render (a run directory or a records folder such as docs/results).
        page: where the results page goes (default ``<out>/results.md``); its records folder is
            :func:`records_folder`, its figures go to ``<page's folder>/figures/``.
        from_trials: train nothing: re-render the page (and the figures whose modules are in ``out``)
            from the records in ``out``.
        command: the command recorded in ``run.json`` and on the page.
        log: receives one line per thing written.
        protocol: the budgets (default: :class:`~torchrl_rnql.experiments.protocol.Protocol`, or
            ``QUICK`` with ``quick``); ``trials`` overrides its ``trials``.
        tuning: with ``from_trials`` only, a tuning record (JSON) shown where run.json has none. A
            run records the tuning its protocol applies: the shipped ``tuning.json``
            (:mod:`~torchrl_rnql.experiments.tuning`) when ``protocol.tuned``, else none.
        readme: a README whose results-summary block is rewritten from the records
            (:func:`~torchrl_rnql.experiments.report.summary.update_readme`).
        resume: continue the interrupted run in ``out`` (its protocol, ``out/protocol.json``, must be
            this one's): its finished trials are kept and not run again.
        overwrite: replace the run in ``out``. Without ``resume`` or ``overwrite``, an ``out`` that
            holds a run's records is refused (ConfigError): nothing overwrites another run's records.

    Returns:
        The path of the results page.
    """
    from torchrl_rnql.experiments.report.figures import make_figures
    from torchrl_rnql.experiments.report.page import environment_record
    from torchrl_rnql.experiments.report.records import _dump, git_state, read_records, run_record, write_records

    out = Path(out)
    page = Path(page) if page is not None else out / "results.md"
    folder, fig_dir = records_folder(page), page.parent / "figures"
    if from_trials:
        if resume or overwrite:
            raise ValueError("from_trials trains nothing: resume and overwrite do not apply")
        if quick or trials is not None or protocol is not None:
            raise ValueError("from_trials re-renders a finished run with its own protocol: "
                             "quick, trials and protocol do not apply")
        rec = read_records(out, tuning_file=tuning)
        figures = make_figures(rec.trials, rec.navigation, rec.run["protocol"], fig_dir, root=out, log=log)
        if folder.resolve() != out.resolve():
            write_records(folder, rec.run, rec.trials, rec.navigation)
            log(f"wrote the records in {folder}")
        if tuning is not None and rec.run.get("tuning") is None and \
                Path(tuning).resolve() != (folder / "tuning.json").resolve():
            from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

            data = Path(tuning).read_bytes()  # copied atomically, as every file the command writes
            atomic_write_bytes(folder / "tuning.json", lambda f: f.write(data))
        wall = rec.run["wall_s"]
    else:
        t0 = time.perf_counter()
        proto = dataclasses.replace(protocol if protocol is not None else (QUICK if quick else Protocol()))
        if trials is not None:
            if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
                raise ValueError(f"trials must be an int >= 1, got {trials!r}")
            proto.trials = trials
        workers = (os.cpu_count() or 1) if workers is None else workers
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        if tuning is not None:
            raise ValueError("tuning: a run records the tuning its protocol applies (the shipped tuning.json "
                             "when protocol.tuned); --tuning only adds a record to a --from_trials re-render")
        from torchrl_rnql.experiments.tuning import load_tuning

        tuning_record = load_tuning() if proto.tuned else None
        commit, dirty = git_state()  # before this run writes anything
        environment = environment_record()
        finished = _prepare_run(out, proto, resume, overwrite, log)
        from torchrl_rnql.experiments.jsonlines import append_record

        # one pool: each (kind, algo)'s seeds train as one batch, then the trials' greedy tests
        # and the navigation runs spread over the workers (protocol.run_protocol); each trial's
        # record is appended as one line as it finishes (experiments.jsonlines), never rewritten
        results, nav_rows = run_protocol(proto, out, workers, done=finished,
                                         sink=lambda r: append_record(out / "trials.jsonl", r))
        log(f"wrote {out / 'trials.jsonl'} ({len(results)} trials) and their modules in {out / 'checkpoints'}")
        _write_json(out / "navigation.json", nav_rows)
        log(f"wrote {out / 'navigation.json'} ({len(nav_rows)} navigation runs)")
        figures = make_figures(results, nav_rows, dataclasses.asdict(proto), fig_dir, root=out, log=log)
        wall = time.perf_counter() - t0
        run = run_record(proto, quick=quick, command=command.strip(), wall_s=wall, commit=commit, dirty=dirty,
                         environment=environment, tuning=tuning_record)
        from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

        atomic_write_bytes(out / "run.json", lambda f: f.write(_dump(run)))
        log(f"wrote {out / 'run.json'}")
        write_records(folder, run, results, nav_rows)
        log(f"wrote the records in {folder}")
    log(f"wrote {len(figures)} figures in {fig_dir}")
    text = render_from_records(page, tuning=tuning if from_trials else None)
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    atomic_write_bytes(page, lambda f: f.write(text.encode("utf-8")))
    if readme is not None:
        from torchrl_rnql.experiments.report.summary import update_readme

        update_readme(readme, read_records(folder, tuning_file=tuning if from_trials else None))
        log(f"wrote the results summary in {readme}")
    log(f"wrote {page} ({wall / 60:.1f} min of wall time{' when the trials ran' if from_trials else ''})")
    return page
