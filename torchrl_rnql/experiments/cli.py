"""The command-line entry points: ``rnql-train``, ``rnql-navigate``, ``rnql-reproduce``, ``rnql-swap-dqn``.

Parsing uses jsonargparse (docs/experiments.md says why): every option has a type, a default, its
choices and a one-line description in ``--help``; ``--config FILE.yaml`` (or JSON) sets options by key,
validated by type. torch and TorchRL are imported only after the arguments are parsed, so ``--help``
and argument errors answer at once. A user error prints one line and exits with status 2.
"""
from __future__ import annotations

import dataclasses
import os
import re
import sys
import typing
from typing import Any, Callable, Optional

from jsonargparse import ActionConfigFile, ArgumentParser, set_parsing_settings

from torchrl_rnql.experiments.config import (
    PRESENTATION_OPTIONS,
    ConfigError,
    Domain,
    SwapArgs,
    TrainConfig,
    check_type,
    make_config,
    make_swap_args,
)

__all__ = ["navigate_main", "reproduce_main", "swap_main", "sweep_main", "train_main"]

set_parsing_settings(docstring_parse_attribute_docstrings=True)

_BOOL_OPTIONS = frozenset(
    f.name for cls in (TrainConfig, SwapArgs) for f in dataclasses.fields(cls) if f.type in (bool, "bool")
)


def _strict_yaml_load(stream: str):
    """jsonargparse's YAML loader, stricter: a duplicate key is an error (not last-wins), and a
    config file's boolean option must be a YAML boolean (``'no'`` in quotes is a string)."""
    import yaml
    from jsonargparse._loaders_dumpers import get_yaml_default_loader, yaml_load

    base = get_yaml_default_loader()

    class _NoDuplicates(base):  # type: ignore[misc, valid-type]
        pass

    def construct_mapping(loader, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return base.construct_mapping(loader, node, deep)

    _NoDuplicates.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    yaml.load(stream, Loader=_NoDuplicates)  # raises on a duplicate key
    value = yaml_load(stream)
    if isinstance(value, dict):
        for key, item in value.items():
            if key in _BOOL_OPTIONS and not isinstance(item, bool):
                raise yaml.YAMLError(f'key "{key}": expected a bool (true or false), got {item!r}')
    return value


def _install_strict_loader() -> None:
    import yaml
    from jsonargparse import set_loader

    set_loader("yaml", _strict_yaml_load, exceptions=(yaml.YAMLError,))


class UsageError(Exception):
    """A user error found after parsing (an unknown world, a missing file...): one line, exit 2."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """The library's user-error types, imported lazily (they live beside torch code)."""
    from rnql_envs import WorldFileError

    from torchrl_rnql.errors import DivergenceError
    from torchrl_rnql.experiments.checkpoints import CheckpointError, OutputError

    return (UsageError, ConfigError, CheckpointError, OutputError, WorldFileError, FileNotFoundError, DivergenceError)


def _run(prog: str, build: Callable[[], ArgumentParser], body: Callable[[Any], Any], argv=None) -> int:
    """Parse, run ``body(namespace)``, and turn user errors into one line on stderr and exit 2."""
    _install_strict_loader()
    parser = build()
    try:
        ns = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except Exception as err:  # jsonargparse.ArgumentError, and its wrapped validation errors
        _fail(prog, " ".join(str(err).split()))
    try:
        body(ns)
    except KeyboardInterrupt as err:  # signals.Interrupted carries its signal; a bare Ctrl-C is SIGINT
        state = getattr(err, "state_path", None)
        text = " ".join(str(err).split())
        message = (f"interrupted: {text}; continue with: {prog} --resume {state}" if state else
                   "; ".join(filter(None, [f"interrupted ({text})" if text else "interrupted",
                                           getattr(err, "resume_hint", "")])))
        print(f"{prog}: {message}", file=sys.stderr)
        return 128 + int(getattr(err, "signum", 2))  # 130 SIGINT, 143 SIGTERM, 129 SIGHUP (experiments.signals)
    except Exception as err:
        if isinstance(err, _user_errors()):
            _fail(prog, " ".join(str(err).split()))
        raise
    return 0


def _fail(prog: str, message: str):
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def _parser(prog: str, description: str) -> ArgumentParser:
    return ArgumentParser(prog=prog, description=description, exit_on_error=False, default_env=False)


def _out_option(parser: ArgumentParser, command: str) -> None:
    parser.add_argument("--out", type=str, default=f"outputs/{command}",
                        help="directory that receives everything this command writes")


def _config_values(ns, cls) -> dict:
    """The dataclass fields of ``cls`` from a parsed namespace, type-checked once more."""
    hints = typing.get_type_hints(cls)
    return {f.name: check_type(f.name, ns[f.name], hints[f.name]) for f in dataclasses.fields(cls)}


def _set_threads() -> None:
    import torch

    if "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(1)  # small networks: one thread is fastest (docs/performance.md)


# ------------------------------------------------------------------------------------- rnql-train
def _train_parser() -> ArgumentParser:
    parser = _parser("rnql-train", "Train a behaviour module (avoidance or goal seeking) online by RNQL, BPQL or DQN. "
                                   "Writes the module (.pt) and TensorBoard logs under --out.")
    parser.add_argument("--config", action=ActionConfigFile, help="a YAML or JSON file of the options below")
    parser.add_class_arguments(TrainConfig, None, fail_untyped=True)
    parser.add_argument("--resume", type=Optional[str], default=None,
                        help="continue the run whose state file this is (<out>/<run>.state.pt), exactly as if it "
                             "had not stopped; its recorded options are used, --out defaults to the file's folder")
    parser.add_argument("--overwrite", action="store_true", help="start afresh where --out holds this run's module "
                        "or state (without it, a fresh run never replaces another run's files)")
    _out_option(parser, "train")
    return parser


def _train(ns) -> None:
    values = _config_values(ns, TrainConfig)
    out = ns.out
    if ns.resume is not None:
        from torchrl_rnql.experiments.run_state import load_run_state

        recorded = {k: v for k, v in load_run_state(ns.resume)["config"].items()
                    if k in {f.name for f in dataclasses.fields(TrainConfig)}}  # a batch records its seeds too
        defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
        clash = sorted(k for k, v in values.items()
                       if k not in PRESENTATION_OPTIONS and v != defaults[k] and v != recorded.get(k))
        if clash:
            raise UsageError("--resume: the run was recorded with other options: "
                             + ", ".join(f"--{k} {recorded.get(k)!r} (not {values[k]!r})" for k in clash))
        values = {**recorded, **{k: values[k] for k in PRESENTATION_OPTIONS if values[k] != defaults[k]}}
        if out == "outputs/train":
            out = os.path.dirname(os.path.abspath(ns.resume))
    cfg = make_config(**values)
    if cfg.world:
        _check_world(cfg.world)
    _set_threads()
    from torchrl_rnql.experiments.training import report, train

    report(train(cfg, out, resume=ns.resume, overwrite=ns.overwrite))


def train_main(argv=None) -> int:
    """``rnql-train``: train one behaviour module."""
    return _run("rnql-train", _train_parser, _train, argv)


# ---------------------------------------------------------------------------------- rnql-navigate
@dataclasses.dataclass
class NavigateOptions:
    """Drive the robot to a goal with the avoidance and goal-seeking modules switched by eq. 9."""

    world: str = "maze"
    """world name (simple, complex, maze, open) or a world YAML file"""
    goal: str = ""
    """named goal of the world ('' = its default goal)"""
    starts: Optional[list[str]] = None
    """named starts (default: every nav_* start of the world)"""
    avoidance: str = ""
    """avoidance checkpoint ('' = the shipped RNQL module)"""
    goal_seeking: str = ""
    """goal-seeking checkpoint ('' = the shipped RNQL module)"""
    safe_distance: float = 15.0
    """d_s of eq. 9 (map units, finite and > 0): below it the avoidance module acts"""
    max_steps: int = 2000
    """step cap of each run, >= 1"""
    video: str = ""
    """also write an animation of the runs to this .gif ('' = none; docs/experiments.md, "Animations")"""
    video_frames: int = 80
    """frames of the --video animation, >= 2 (steps subsampled evenly: a longer run gives no bigger file)"""


_NAVIGATE_DOMAINS = {"max_steps": Domain(1), "safe_distance": Domain(0, low_open=True), "video_frames": Domain(2)}
"""The numeric options of ``rnql-navigate``: max_steps >= 1, safe_distance finite and > 0, video_frames >= 2."""


def _check_world(name: str):
    import rnql_envs

    try:
        return rnql_envs.World.load(name)
    except rnql_envs.WorldFileError:
        raise
    except (OSError, KeyError, ValueError) as err:
        raise UsageError(f"world {name!r}: {err}; known worlds are {rnql_envs.available_worlds()}") from None


def _navigate_parser() -> ArgumentParser:
    parser = _parser("rnql-navigate", NavigateOptions.__doc__ + " Prints a table and writes a figure under --out.")
    parser.add_argument("--config", action=ActionConfigFile, help="a YAML or JSON file of the options below")
    parser.add_class_arguments(NavigateOptions, None, fail_untyped=True)
    _out_option(parser, "navigate")
    return parser


def _navigate(ns) -> None:
    opts = NavigateOptions(**{f.name: ns[f.name] for f in dataclasses.fields(NavigateOptions)})
    for name, domain in _NAVIGATE_DOMAINS.items():  # before any work; check_type refuses nan and inf
        domain.check(name, check_type(name, getattr(opts, name), typing.get_type_hints(NavigateOptions)[name]))
    world = _check_world(opts.world)
    if opts.goal and opts.goal not in world.goals:
        raise UsageError(f"--goal: world {world.name!r} has no goal {opts.goal!r}; its goals are {sorted(world.goals)}")
    starts = opts.starts or sorted(name for name in world.starts if name.startswith("nav_"))
    if not starts:
        raise UsageError(f"world {world.name!r} has no nav_* starts; pass --starts")
    unknown = [s for s in starts if s not in world.starts]
    if unknown:
        raise UsageError(f"--starts: unknown starts {unknown} for world {world.name!r}; it has {sorted(world.starts)}")
    for flag, path in (("--avoidance", opts.avoidance), ("--goal_seeking", opts.goal_seeking)):
        if path and not os.path.isfile(path):
            raise UsageError(f"{flag}: no checkpoint at {path}")
    _set_threads()
    from torchrl_rnql.experiments.animation import check_video_path, write_animation
    from torchrl_rnql.experiments.checkpoints import check_writable
    from torchrl_rnql.experiments.navigation import navigate, plot_results, results_table

    video = opts.video and check_video_path(opts.video)  # a .gif whose folder takes files
    check_writable(ns.out)  # before the runs, not after them
    results = navigate(opts.world, opts.goal or None, starts, avoidance=opts.avoidance or None,
                       goal_seeking=opts.goal_seeking or None, safe_distance=opts.safe_distance,
                       max_steps=opts.max_steps)
    print(results_table(results))
    tag = re.sub(r"[^\w.-]", "_", world.name + (f"_{opts.goal}" if opts.goal else "")).lstrip(".")  # inside --out
    title = f"Combined navigation in {world.name} (switching function, eq. 9)"
    figure = plot_results(results, os.path.join(ns.out, f"navigate_{tag}.png"), title=title)
    print(f"\nreached the goal from {sum(r.success for r in results)}/{len(results)} starts\nwrote {figure}")
    if video:
        print(f"wrote {write_animation(results, video, frames=opts.video_frames, title=title)}")


def navigate_main(argv=None) -> int:
    """``rnql-navigate``: the main job, combined navigation with the shipped (or given) modules."""
    return _run("rnql-navigate", _navigate_parser, _navigate, argv)


# --------------------------------------------------------------------------------- rnql-reproduce
def _reproduce_parser() -> ArgumentParser:
    parser = _parser("rnql-reproduce", "The paper's evaluation (Tables 2-5, combined navigation): trains every "
                                       "trial, tests it, and writes the results page, figures and raw records under --out.")
    parser.add_argument("--quick", action="store_true", help="few trials and small caps: a smoke test of about a minute")
    parser.add_argument("--trials", type=Optional[int], default=None, help="trials per algorithm (null: 20, or 2 with --quick)")
    parser.add_argument("--workers", type=Optional[int], default=None, help="worker processes (null: one per CPU)")
    parser.add_argument("--page", type=Optional[str], default=None,
                        help="where the results page goes, figures beside it in figures/ (default: <out>/results.md); "
                             "maintainers regenerate the docs with --page docs/results.md")
    parser.add_argument("--from_trials", action="store_true",
                        help="re-render the page (and the figures whose modules are there) from the records in --out, "
                             "no training; --out docs/results --page docs/results.md re-renders the committed page")
    parser.add_argument("--tuning", type=Optional[str], default=None,
                        help="with --from_trials: a tuning record (JSON) to show where run.json has none (a run records "
                             "the shipped tuning it applies)")
    parser.add_argument("--readme", type=Optional[str], default=None,
                        help="rewrite the results-summary block of this README from the records (maintainers: README.md)")
    parser.add_argument("--out", type=Optional[str], default=None,
                        help="directory that receives everything this command writes "
                             "(null: outputs/reproduce, or outputs/reproduce-quick with --quick)")
    parser.add_argument("--resume", action="store_true", help="continue the interrupted run in --out (same --quick "
                        "and --trials): its finished trials are kept, the others run")
    parser.add_argument("--overwrite", action="store_true", help="replace the run in --out (without it, an --out "
                        "holding a run's records is refused)")
    return parser


def _reproduce(ns) -> None:
    if ns.trials is not None and ns.trials < 1:
        raise UsageError(f"--trials: must be >= 1, got {ns.trials}")
    if ns.workers is not None and ns.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {ns.workers}")
    if ns.out is None:  # a quick run never overwrites a full run's records
        ns.out = "outputs/reproduce-quick" if ns.quick else "outputs/reproduce"
    if ns.from_trials and not os.path.isfile(os.path.join(ns.out, "run.json")):
        raise UsageError(f"--from_trials: no run records in {ns.out} (run.json is missing)")
    if ns.from_trials and (ns.quick or ns.trials is not None):
        raise UsageError("--from_trials re-renders a finished run with its own protocol: --quick and --trials do not apply")
    if ns.resume and ns.overwrite or ns.from_trials and (ns.resume or ns.overwrite):
        raise UsageError("--resume and --overwrite: choose one" if ns.resume and ns.overwrite else
                         "--from_trials trains nothing: --resume and --overwrite do not apply")
    if ns.tuning is not None and not os.path.isfile(ns.tuning):
        raise UsageError(f"--tuning: no file {ns.tuning}")
    if ns.tuning is not None and not ns.from_trials:
        raise UsageError("--tuning applies to --from_trials only: a run records the shipped tuning it applies")
    if ns.readme is not None:
        from torchrl_rnql.experiments.report.summary import BEGIN, END

        text = open(ns.readme).read() if os.path.isfile(ns.readme) else ""
        if text.count(BEGIN) != 1 or text.count(END) != 1:
            raise UsageError(f"--readme: {ns.readme} has no results-summary block (one {BEGIN!r} ... {END!r})")
    _set_threads()
    from torchrl_rnql.experiments.reproduction import reproduce

    from torchrl_rnql.experiments.signals import handle_signals

    argv = " ".join(sys.argv[1:])
    try:
        with handle_signals():  # SIGINT/SIGTERM/SIGHUP: the trials appended stay, the workers stop
            reproduce(quick=ns.quick, trials=ns.trials, workers=ns.workers, out=ns.out, page=ns.page,
                      from_trials=ns.from_trials, command=f"rnql-reproduce {argv}".strip(), tuning=ns.tuning,
                      readme=ns.readme, resume=ns.resume, overwrite=ns.overwrite)
    except KeyboardInterrupt as err:
        if not ns.from_trials:
            err.resume_hint = f"the finished trials are in {ns.out}/trials.jsonl; continue with --resume"
        raise


def reproduce_main(argv=None) -> int:
    """``rnql-reproduce``: the paper's experiments, written as tables, figures and raw records."""
    return _run("rnql-reproduce", _reproduce_parser, _reproduce, argv)


# ---------------------------------------------------------------------------------- rnql-swap-dqn
def _swap_parser() -> ArgumentParser:
    parser = _parser("rnql-swap-dqn", "One TorchRL DQN pipeline; --algo swaps in RNQL or BPQL by the network, "
                                      "loss and update lines. Writes TensorBoard logs and result.json under --out.")
    parser.add_argument("--config", action=ActionConfigFile, help="a YAML or JSON file of the options below")
    parser.add_class_arguments(SwapArgs, None, fail_untyped=True)
    return parser


def _swap(ns) -> None:
    args = make_swap_args(**_config_values(ns, SwapArgs))  # the domains, before torch is imported
    from torchrl_rnql.experiments.swap import run

    run(args)  # checks the env and the device (check_run) before any work


def swap_main(argv=None) -> int:
    """``rnql-swap-dqn``: RNQL swapped into a TorchRL DQN pipeline."""
    return _run("rnql-swap-dqn", _swap_parser, _swap, argv)


# ------------------------------------------------------------------------------------ rnql-sweep
@dataclasses.dataclass
class SweepOptions:
    """Train every combination of --grid with every seed, on Ray or in local processes."""

    grid: dict[str, list[Any]] = dataclasses.field(default_factory=dict)
    """options to sweep and their values, as a YAML/JSON mapping of lists (an example is in docs/sweeps.md)"""
    seeds: list[int] = dataclasses.field(default_factory=lambda: [1000, 1001, 1002])
    """seeds of every grid point (tune on seeds disjoint from those you report)"""
    base: dict[str, Any] = dataclasses.field(default_factory=dict)
    """rnql-train options shared by every cell, as a YAML/JSON mapping"""
    test_steps: Optional[int] = None
    """greedy steps of each test run (null: the cells' success_steps)"""
    backend: str = "ray"
    """ray (a local Ray instance, or the cluster at --address) or local (spawned processes)"""
    address: Optional[str] = None
    """address of a running Ray cluster (e.g. 10.0.0.1:6379 or auto); null starts a local instance"""
    workers: Optional[int] = None
    """CPUs of a local Ray instance, or local processes (null: the number of CPUs)"""
    learners_per_unit: Optional[int] = None
    """seeds of one grid point trained as one batch by one Ray task or process (null: all of them)"""
    plot: list[str] = dataclasses.field(default_factory=list)
    """options to plot the success rate against, one figure each (default: every option of the grid)"""


def _sweep_parser() -> ArgumentParser:
    parser = _parser("rnql-sweep", SweepOptions.__doc__ + " Results stream to <out>/results.jsonl; a sweep run "
                                   "again with --resume skips the cells already there. Writes a table and figures under --out.")
    parser.add_argument("--config", action=ActionConfigFile, help="a YAML or JSON file of the options below")
    parser.add_class_arguments(SweepOptions, None, fail_untyped=True)
    _out_option(parser, "sweep")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep in --out: run only its cells missing from results.jsonl (the base "
                             "options and --test_steps must be the recorded sweep's; grid values and seeds may be added)")
    parser.add_argument("--overwrite", action="store_true", help="replace the records of the sweep in --out "
                        "(without it, a used --out is refused)")
    return parser


def _sweep(ns) -> None:
    opts = SweepOptions(**{f.name: ns[f.name] for f in dataclasses.fields(SweepOptions)})
    if opts.backend not in ("ray", "local"):
        raise UsageError(f"--backend: expected ray or local, got {opts.backend!r}")
    if (opts.learners_per_unit is not None and opts.learners_per_unit < 1) or (opts.workers is not None and opts.workers < 1):
        raise UsageError("--learners_per_unit and --workers must be >= 1")
    if not opts.grid:
        raise UsageError("--grid: name at least one option and its values, e.g. --grid '{alpha: [0.3, 1.0]}'")
    unknown = [p for p in opts.plot if p not in opts.grid]
    if unknown:
        raise UsageError(f"--plot: {unknown} are not options of the grid {sorted(opts.grid)}")
    import pathlib

    from torchrl_rnql.experiments.sweep import SweepSpec, make_cells, plot_success, run_sweep, success_table

    spec = SweepSpec(grid=opts.grid, seeds=opts.seeds, base=opts.base, test_steps=opts.test_steps)
    make_cells(spec)  # validates every cell's options (seeds, test_steps, worlds) before anything starts
    if opts.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UsageError("--backend ray needs Ray: pip install 'torchrl-rnql[ray]', or pass --backend local") from None
    from torchrl_rnql.experiments.signals import handle_signals

    try:
        with handle_signals():  # SIGINT/SIGTERM/SIGHUP: the records appended stay, the workers stop
            records = run_sweep(spec, ns.out, backend=opts.backend, address=opts.address, workers=opts.workers,
                                learners_per_unit=opts.learners_per_unit, resume=ns.resume, overwrite=ns.overwrite)
    except KeyboardInterrupt as err:
        err.resume_hint = f"the finished cells are in {ns.out}/results.jsonl; continue with --resume"
        raise
    for param in opts.plot or sorted(opts.grid):
        print(success_table(records, param))
        figure = plot_success(records, param, pathlib.Path(ns.out) / f"success_{param}.png")
        print(f"wrote {figure}")


def sweep_main(argv=None) -> int:
    """``rnql-sweep``: seeds x hyperparameters, on Ray or local processes."""
    return _run("rnql-sweep", _sweep_parser, _sweep, argv)
