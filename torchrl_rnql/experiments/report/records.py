"""The records a results page is rendered from, and the provenance of a run (``run.json``).

A page is rendered from one *records folder* only (docs/results/ for docs/results.md):

* ``run.json`` - :func:`run_record`: the command, its wall time, the full commit and whether the
  tree was dirty, the versions, the protocol, every unit's full training configuration, the rules
  the greedy runs end by, and the tuning record (or null);
* ``trials.jsonl`` - one compact JSON record per trial (:func:`compact_trial`);
* ``navigation.json`` - the combined-navigation runs, one per line;
* optional ``tuning.json`` (used where run.json has no tuning record), ``sensitivity.jsonl`` and
  ``sensitivity.json`` (``{"command": ...}``, the command that produced it).

Every file is written atomically and deterministically (sorted keys), so that writing the records
of the same run twice gives the same bytes.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math
import subprocess
from pathlib import Path
from typing import Optional

__all__ = ["RECORD_FILES", "Records", "TRIAL_KEYS", "compact_trial", "git_state", "read_records", "run_record", "write_records"]

RECORD_FILES = ("run.json", "trials.jsonl", "navigation.json")
_FLOATS = ("train_time_s", "check_time_s", "lsqi_lambda")
_DROPPED = ("init_failed",)  # derivable: failure == "init"


def _git(*args: str, cwd=None) -> Optional[str]:
    try:
        proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=False, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout if proc.returncode == 0 else None


def git_state(cwd=None) -> tuple[str, bool]:
    """``(full commit hash, dirty)`` of the repository around ``cwd``; ``("unknown", False)`` outside one.

    Dirty: a tracked file is modified (``git status --porcelain --untracked-files=no`` is not empty).
    """
    commit = (_git("rev-parse", "HEAD", cwd=cwd) or "").strip()
    if not commit:
        return "unknown", False
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=cwd)
    return commit, bool(status and status.strip())


def _plain(value):
    """JSON-ready: NaN and infinities become null, tuples lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def compact_trial(record: dict) -> dict:
    """A trial record as the records folder keeps it: everything but what is derivable, NaN as null."""
    return _plain({k: v for k, v in record.items() if k not in _DROPPED})


def _field_docs(cls) -> dict:
    """The attribute docstrings of a dataclass (the string under each field)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr) \
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _rules() -> dict:
    """The rules the greedy runs end by, and the tasks' environments, as the code defines them now."""
    from rnql_envs.robot_env import RobotEnv
    from torchrl_rnql.experiments.behaviours import TASKS, StallDetector

    def defaults(fn, skip=()):
        return {n: _plain(p.default) for n, p in inspect.signature(fn).parameters.items()
                if p.default is not inspect.Parameter.empty and n not in skip
                and isinstance(p.default, (int, float, str, bool, tuple, type(None)))}

    tasks = {name: dict(env_id=t.env_id, default_world=t.default_world, train_start=_plain(t.train_start),
                        check_start=_plain(t.check_start), check_starts_all=_plain(list(t.check_starts("all"))),
                        stall_rule=t.make_until is StallDetector,
                        env_kwargs=_plain(dict(t.env_kwargs))) for name, t in TASKS.items()}
    skip = ("world", "start", "goal", "render_mode", "max_episode_steps")
    return dict(stall=defaults(StallDetector), tasks=tasks, environment_defaults=defaults(RobotEnv.__init__, skip))


def run_record(proto, *, quick: bool, command: str, wall_s: float, commit: str, dirty: bool, environment: dict,
               tuning: Optional[dict]) -> dict:
    """``run.json``: the provenance of a run and the exact configuration of each of its units.

    Each unit's configuration is read through ``protocol._train_config`` (the one the trials used),
    its seed left out; if two seeds of a unit differed in anything else, ``configs_by_seed`` holds each.
    """
    from torchrl_rnql.experiments.config import TrainConfig
    from torchrl_rnql.experiments.protocol import ALGORITHMS, UNITS, _train_config

    seeds = list(range(proto.trials))
    units = []
    for kind, algo in UNITS:
        cfgs = [dataclasses.asdict(_train_config(kind, algo, s, proto)) for s in seeds]
        for c in cfgs:
            del c["seed"]
        unit = dict(kind=kind, algo=algo, label=ALGORITHMS[algo][1], seeds=seeds, config=_plain(cfgs[0]))
        if any(c != cfgs[0] for c in cfgs):
            unit["configs_by_seed"] = {str(s): _plain(c) for s, c in zip(seeds, cfgs)}
        units.append(unit)
    return dict(schema=1, command=command, quick=bool(quick), wall_s=wall_s, commit=commit, dirty=bool(dirty),
                environment=environment, protocol=dataclasses.asdict(proto), units=units,
                config_docs=_field_docs(TrainConfig), rules=_rules(), tuning=tuning)


@dataclasses.dataclass
class Records:
    """What a page is rendered from (:func:`read_records`)."""

    run: dict
    trials: list
    navigation: list
    tuning: Optional[dict] = None
    sensitivity: Optional[list] = None
    sensitivity_meta: Optional[dict] = None


def _dump(data, *, lines: bool = False) -> bytes:
    if lines:  # one item a line: small diffs
        return ("[\n" + ",\n".join(json.dumps(_plain(x), sort_keys=True, separators=(",", ":")) for x in data)
                + "\n]\n").encode("utf-8")
    return (json.dumps(_plain(data), sort_keys=True, indent=1) + "\n").encode("utf-8")


def write_records(folder, run: dict, trials: list, navigation: list) -> list[Path]:
    """Write the records folder's three files (atomically); returns their paths."""
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    trials = sorted(trials, key=lambda r: (r["kind"], r["algo"], r["seed"]))
    blobs = {"run.json": _dump(run), "navigation.json": _dump(navigation, lines=True),
             "trials.jsonl": "".join(json.dumps(compact_trial(r), sort_keys=True, separators=(",", ":")) + "\n"
                                     for r in trials).encode("utf-8")}
    for name, blob in blobs.items():
        atomic_write_bytes(folder / name, lambda f, b=blob: f.write(b))
    return [folder / name for name in RECORD_FILES]


TRIAL_KEYS = ("kind", "algo", "seed", "converged", "failure", "checkpoint", "tests")
"""The keys every trial record has (a line without them is not a trial's record)."""


def _bad(path, what: str):
    from torchrl_rnql.experiments.config import ConfigError

    return ConfigError(f"{path}: {what}; the records are incomplete or corrupt (rerun the run with --resume, "
                       "or restore the file)")


def _json_file(path: Path, kind=None):
    """The JSON of ``path``; ConfigError naming the file if it is empty, not JSON, or not a ``kind``."""
    try:
        data = json.loads(path.read_bytes())
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise _bad(path, f"not JSON ({' '.join(str(err).split())})") from None
    if kind is not None and not isinstance(data, kind):
        raise _bad(path, f"expected a JSON {'object' if kind is dict else 'list'}, got {type(data).__name__}")
    return data


def _json_lines(path: Path, keys=()) -> list:
    """The records of a JSON Lines file; ConfigError naming the file and the line of the first one
    that is not JSON or not an object with ``keys``."""
    out = []
    for number, raw in enumerate(path.read_bytes().splitlines(), 1):
        if not raw.strip():
            continue
        try:
            r = json.loads(raw)
        except ValueError:
            raise _bad(path, f"line {number} is not a complete JSON record (a torn write?)") from None
        if not (isinstance(r, dict) and all(k in r for k in keys)):
            raise _bad(path, f"line {number} is not a record with {', '.join(keys) or 'a JSON object'}")
        out.append(r)
    return out


def _trial(r: dict) -> dict:
    for k in _FLOATS:  # null in the records is NaN in the code
        if k in r and r[k] is None:
            r[k] = math.nan
    r.setdefault("init_failed", r.get("failure") == "init")
    return r


def read_records(folder, *, tuning_file=None) -> Records:
    """The records of ``folder`` (a records folder, or a run's ``--out``); FileNotFoundError naming
    what is missing. The tuning record is run.json's, else ``tuning_file``'s (default
    ``<folder>/tuning.json``, where it exists)."""
    folder = Path(folder)
    missing = [name for name in RECORD_FILES if not (folder / name).is_file()]
    if missing:
        raise FileNotFoundError(f"no finished run in {folder} (missing {', '.join(missing)}); "
                                "run without --from_trials first, or pass that run's --out")
    run = _json_file(folder / "run.json", dict)
    missing = [k for k in ("protocol", "wall_s", "units") if k not in run]
    if missing:
        raise _bad(folder / "run.json", f"not a run record (no {', '.join(missing)})")
    trials = [_trial(r) for r in _json_lines(folder / "trials.jsonl", TRIAL_KEYS)]
    if not trials:
        raise _bad(folder / "trials.jsonl", "no trial records (an interrupted run?)")
    trials.sort(key=lambda r: (r["kind"], r["algo"], r["seed"]))
    navigation = _json_file(folder / "navigation.json", list)
    tuning = run.get("tuning")
    if tuning is None:
        path = Path(tuning_file) if tuning_file is not None else folder / "tuning.json"
        if tuning_file is not None or path.is_file():
            tuning = _json_file(path, dict)
    sens, meta = None, None
    if (folder / "sensitivity.jsonl").is_file():
        sens = _json_lines(folder / "sensitivity.jsonl")
        if (folder / "sensitivity.json").is_file():
            meta = _json_file(folder / "sensitivity.json", dict)
    return Records(run, trials, navigation, tuning, sens, meta)
