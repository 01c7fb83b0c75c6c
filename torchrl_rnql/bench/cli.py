"""``rnql-bench``: the learning benchmark suite's command (docs/benchmarks.md).

    rnql-bench run --tasks CartPole-v1 --algos rnql-robust sb3-dqn sb3-ppo --seeds 0 1 --records runs.jsonl --page runs.md
    rnql-bench report --records runs.jsonl --page runs.md          # the page, from the records only
    rnql-bench merge piece1.jsonl piece2.jsonl --records all.jsonl  # add pieces run elsewhere
    rnql-bench drop rnql-robust --records runs.jsonl               # forget an algorithm's runs
    rnql-bench tune --tasks CartPole-v1 --algos dqn                # the tuning grid's missing cells, the table
    rnql-bench robust-table benchmarks/results/robust_tune/*.jsonl  # docs/robust.md's tuning tables
    rnql-bench remedies --configs rnql bpql dqn --seeds 0 1 2 --records cartpole.jsonl   # docs/performance.md
    rnql-bench robust-remedies --configs robust rls --seeds 1000 1001 --records robust.jsonl  # docs/robust.md

Parsed as the other ``rnql-*`` commands are (jsonargparse, :mod:`torchrl_rnql.experiments.cli`): torch
is imported only after the arguments are checked, and a user error is one line on stderr, exit 2.
"""
from __future__ import annotations

from typing import Optional

from jsonargparse import ArgumentParser

from torchrl_rnql.experiments.cli import UsageError, _parser, _run, _set_threads

__all__ = ["bench_main"]

PROG = "rnql-bench"


def _records(parser: ArgumentParser, help: str) -> None:
    parser.add_argument("--records", type=str, required=True, help=help)


def _run_parser() -> ArgumentParser:
    from torchrl_rnql.bench.tasks import ALGOS, TASKS

    p = _parser(f"{PROG} run", "Run every (task, algorithm, seed) missing from --records; each run's record "
                               "is appended as it finishes (calls may run in parallel on one file).")
    p.add_argument("--tasks", nargs="+", type=str, required=True, help=f"any of {', '.join(TASKS)}")
    p.add_argument("--algos", nargs="+", type=str, required=True,
                   help=f"any of {', '.join(ALGOS)} (sb3-dqn, sb3-ppo: Stable-Baselines3 with rl-baselines3-zoo's "
                        "hyperparameters)")
    p.add_argument("--seeds", nargs="+", type=int, required=True, help="distinct seeds >= 0")
    _records(p, "the run records (JSON Lines): read, and each new run appended")
    p.add_argument("--frames", type=Optional[int], default=None,
                   help="budget of every run (default: per task and algorithm, see docs/benchmarks.md)")
    p.add_argument("--eval_every", type=int, default=1000, help="frames between greedy evaluations (gym tasks)")
    p.add_argument("--frames_per_batch", type=int, default=50, help="Collector batch of rnql-robust --per_seed")
    p.add_argument("--success_steps", type=int, default=50_000,
                   help="avoidance: the collision-free greedy steps of the stop rule (the paper's 50,000)")
    p.add_argument("--robust", nargs="*", type=str, default=[], metavar="FIELD=VALUE",
                   help="rnql-robust: override fields of the preset (tuning runs; recorded in the options)")
    p.add_argument("--set", nargs="*", type=str, default=[], metavar="FIELD=VALUE", dest="overrides",
                   help="rnql/bpql/dqn on the gym tasks: change an option (tuning runs; recorded in the options)")
    p.add_argument("--tuned", action="store_true",
                   help="rnql/bpql/dqn on the gym tasks: the configuration rnql-bench tune chose from the tuning "
                        "seeds' records (in --tuning_dir)")
    p.add_argument("--tuning_dir", type=Optional[str], default=None,
                   help="the tuning records of --tuned (default: benchmarks/results/gym_tune)")
    p.add_argument("--per_seed", action="store_true",
                   help="rnql-robust on a gym task: one Collector run per seed (make_learner) instead of a batch")
    p.add_argument("--protocol", type=str, default="v1",
                   help="v1 (default): a gym run stops at its first solve; v2 (docs/benchmarks.md, \"Suite v2 "
                        "protocol\"; gym tasks only): every run trains its whole budget, judged by a held-out final "
                        "score, with the learning-curve metrics in its record")
    p.add_argument("--alone", action="store_true",
                   help="with --protocol v2: rnql/rnql-robust/bpql/dqn run each seed as its own batch of one (the "
                        "wall time alone; without it the seeds share one batch); on the robot tasks (v1) each seed "
                        "trains by itself, its record marked alone")
    p.add_argument("--page", type=Optional[str], default=None,
                   help="then write the page of every record in --records (as rnql-bench report)")
    p.add_argument("--progress", type=bool, default=True, help="show progress bars")
    return p


def _report_parser() -> ArgumentParser:
    p = _parser(f"{PROG} report", "Write the benchmark page from the run records only (figures in "
                                  "<its folder>/figures/benchmarks/).")
    _records(p, "the run records (JSON Lines)")
    p.add_argument("--page", type=str, required=True, help="the page to write (maintainers: docs/benchmarks.md)")
    p.add_argument("--tuning_dir", type=Optional[str], default=None,
                   help="the gym tuning records its tuning section reads (default: benchmarks/results/gym_tune)")
    return p


def _merge_parser() -> ArgumentParser:
    p = _parser(f"{PROG} merge", "Append the runs of record files that --records lacks (no runs).")
    p.add_argument("pieces", nargs="+", type=str, help="record files (JSON Lines)")
    _records(p, "the record file to extend")
    return p


def _drop_parser() -> ArgumentParser:
    p = _parser(f"{PROG} drop", "Remove every record of some algorithms from --records (to run a changed one "
                                "again; not while a run appends to it).")
    p.add_argument("algos", nargs="+", type=str, help="the algorithms whose records go")
    _records(p, "the record file")
    p.add_argument("--tasks", nargs="*", type=str, default=[], help="only on these tasks (default: every task)")
    p.add_argument("--protocol", type=Optional[str], default=None,
                   help="only the records of this protocol, v1 or v2 (default: both)")
    return p


def _tune_parser() -> ArgumentParser:
    from torchrl_rnql.bench import tuning

    p = _parser(f"{PROG} tune", "Run the missing cells of the gym tuning grid (the tuning seeds as one batch per "
                                "configuration), then print its table and each algorithm's choice.")
    p.add_argument("--tasks", nargs="+", type=str, default=list(tuning.TASKS), help="tuned tasks")
    p.add_argument("--algos", nargs="+", type=str, default=list(tuning.BASE), help="tuned algorithms")
    p.add_argument("--dir", type=str, default=str(tuning.TUNE_DIR), help="the tuning records' folder")
    p.add_argument("--table_only", action="store_true", help="run nothing: print the table of --dir")
    p.add_argument("--progress", type=bool, default=True, help="show progress bars")
    return p


def _robust_table_parser() -> ArgumentParser:
    p = _parser(f"{PROG} robust-table", "Print docs/robust.md's tuning tables from record files of the robust "
                                        "preset's tuning runs (seeds 1000 and up), each file named for what it tried.")
    p.add_argument("files", nargs="+", type=str, help="record files (JSON Lines)")
    return p


def _remedies_parser() -> ArgumentParser:
    p = _parser(f"{PROG} remedies", "RNQL's stabilising remedies against BPQL and DQN on CartPole-v1, one "
                                    "transition per update (bench.remedies; docs/performance.md).")
    p.add_argument("--configs", nargs="+", type=str, default=["rnql", "bpql", "dqn"], help="bench.remedies.CONFIGS")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=30_000)
    p.add_argument("--eval_every", type=int, default=2_000)
    p.add_argument("--num_hidden", type=Optional[int], default=None, help="override L of every config")
    _records(p, "the run records (JSON Lines): each run appended")
    p.add_argument("--summarize", action="store_true", help="run nothing: print the table of --records")
    return p


def _robust_remedies_parser() -> ArgumentParser:
    p = _parser(f"{PROG} robust-remedies", "The robust preset with each remedy on and off, one seed at a time "
                                           "(bench.remedies; docs/robust.md, \"Measurements\").")
    p.add_argument("--configs", nargs="+", type=str, default=["robust"], help="bench.remedies.ROBUST_CONFIGS")
    p.add_argument("--seeds", nargs="+", type=int, default=[1000, 1001, 1002])
    p.add_argument("--frames", type=int, default=25_000)
    p.add_argument("--env", type=str, default="CartPole-v1", help="CartPole-v1 or Acrobot-v1")
    p.add_argument("--eval_every", type=int, default=1000)
    p.add_argument("--frames_per_batch", type=int, default=50)
    _records(p, "the run records (JSON Lines): each run appended")
    p.add_argument("--summarize", action="store_true", help="run nothing: print the table of --records")
    return p


def _worlds_parser() -> ArgumentParser:
    p = _parser(f"{PROG} worlds", "Navigation on generated unknown worlds: every controller from every planner-proven "
                                  "pair of a world set, one record per run (docs/unknown_worlds.md).")
    _records(p, "the run records (JSON Lines): read, and each new run appended (trajectories beside it)")
    p.add_argument("--set", type=str, default="reported", help="tuning or reported")
    from torchrl_rnql.bench.worlds import LEVELS

    p.add_argument("--levels", nargs="+", type=str, default=list(LEVELS), help="difficulty levels")
    p.add_argument("--limit", type=Optional[int], default=None, help="the first worlds of each level only (a smoke run)")
    p.add_argument("--controllers", nargs="*", type=str, default=[],
                   help="reactive controllers (potential_field, bug) and the shipped modules (rnql-shipped, bpql-shipped)")
    p.add_argument("--suite_records", type=Optional[str], default=None,
                   help="the records of rnql-bench run on RNQL/Avoidance-v0 and RNQL/GoalSeeking-v0 whose modules "
                        "to drive (with --algos and --seeds)")
    p.add_argument("--algos", nargs="*", type=str, default=[], help="the suite algorithms whose modules to drive")
    p.add_argument("--seeds", nargs="*", type=int, default=[], help="their training seeds")
    p.add_argument("--max_steps", type=int, default=2000, help="the step cap of a run (its ending: timeout)")
    p.add_argument("--switch_tuning", type=Optional[str], default=None,
                   help="the switch's tuning records: drive each learned algorithm at its tuned safe distance "
                        "(runs labelled <algo>:tuned)")
    p.add_argument("--tune_switch", action="store_true",
                   help="tune the switch's safe distance of --algos (modules of --suite_records, --seeds: tuning "
                        "seeds) on the tuning worlds, the reactive controllers' budget; --records gets the tuning "
                        "records (rewritten whole)")
    p.add_argument("--check", action="store_true", help="run nothing: regenerate the set, compare it with the "
                                                       "committed manifest and print its hash")
    p.add_argument("--write_worlds", type=Optional[str], default=None,
                   help="also write the set's world files (JSON) into this folder, for rnql-navigate --world PATH")
    p.add_argument("--page", type=Optional[str], default=None, help="then write the page of every record in --records")
    p.add_argument("--progress", type=bool, default=True, help="show a progress bar")
    return p


SUBCOMMANDS = {"run": _run_parser, "report": _report_parser, "merge": _merge_parser, "drop": _drop_parser,
               "tune": _tune_parser, "robust-table": _robust_table_parser, "remedies": _remedies_parser,
               "robust-remedies": _robust_remedies_parser,
               "worlds": _worlds_parser}


def _bench_parser() -> ArgumentParser:
    parser = _parser(PROG, "The learning benchmark suite: every task x algorithm x seed, one record per run, "
                           "and the page computed from the records (docs/benchmarks.md).")
    sub = parser.add_subcommands(dest="command")
    for name, build in SUBCOMMANDS.items():
        child = build()
        sub.add_subcommand(name, child, help=child.description)
    return parser


def _check_files(paths) -> None:
    import os

    for path in paths:
        if not os.path.isfile(path):
            raise UsageError(f"no record file {path}")


def _body(argv):
    def body(ns) -> None:
        from torchrl_rnql.bench.records import BenchError
        from torchrl_rnql.experiments.signals import handle_signals

        try:
            with handle_signals():  # SIGINT/SIGTERM/SIGHUP: the records appended stay; exit 128+signal
                _dispatch(ns.command, ns[ns.command], argv)
        except BenchError as err:
            raise UsageError(str(err)) from None
        except KeyboardInterrupt as err:
            if "records" in ns[ns.command]:
                err.resume_hint = (f"the finished runs are in {ns[ns.command].records}; the same command "
                                   "runs the missing ones")
            raise
    return body


def _dispatch(command: str, ns, argv) -> None:
    from torchrl_rnql.bench import records, suite, tuning

    if command == "run":
        from torchrl_rnql.bench.tasks import BATCHED_FIELDS

        options = suite.SuiteOptions(
            tasks=ns.tasks, algos=ns.algos, seeds=ns.seeds, records=ns.records, frames=ns.frames,
            eval_every=ns.eval_every, frames_per_batch=ns.frames_per_batch, success_steps=ns.success_steps,
            robust=suite.robust_fields(ns.robust), tuned=ns.tuned, tuning_dir=ns.tuning_dir, per_seed=ns.per_seed,
            overrides=suite.batched_fields(ns.overrides, [a for a in ns.algos if a in BATCHED_FIELDS]),
            progress=ns.progress, protocol=ns.protocol, alone=ns.alone)
        runs = suite.run_suite(options, argv=argv)
        if ns.page:
            _write_page(runs, ns)
    elif command == "report":
        _check_files([ns.records])
        _write_page(records.load_records(ns.records), ns)
    elif command == "merge":
        _check_files(ns.pieces)
        print(f"{ns.records}: {len(suite.merge(ns.pieces, ns.records))} records")
    elif command == "drop":
        _known(ns.algos, "algos")
        _known(ns.tasks, "tasks")
        if ns.protocol not in (None, "v1", "v2"):
            raise records.BenchError(f"--protocol: must be v1 or v2, got {ns.protocol!r}")
        _check_files([ns.records])
        left = records.drop_records(ns.records, ns.algos, ns.tasks, ns.protocol)
        print(f"{ns.records}: {len(left)} records after dropping {ns.algos}" + (f" on {ns.tasks}" if ns.tasks else "")
              + (f" ({ns.protocol} only)" if ns.protocol else ""))
    elif command == "tune":
        unknown = [t for t in ns.tasks if t not in tuning.TASKS] + [a for a in ns.algos if a not in tuning.BASE]
        if unknown:
            raise UsageError(f"tune: {unknown} not in the tuning grid ({list(tuning.TASKS)} x {list(tuning.BASE)})")
        if not ns.table_only:
            tuning.run(ns.tasks, ns.algos, ns.dir, ns.progress, argv=argv)
        print(tuning.table(ns.dir))
    elif command == "worlds":
        _worlds(ns, argv)
    elif command == "robust-table":
        _check_files(ns.files)
        print(tuning.robust_table(ns.files))
    else:
        _remedies(command, ns)


def _worlds(ns, argv) -> None:
    from torchrl_rnql.bench import world_bench, worlds

    if ns.set not in worlds.SETS:
        raise UsageError(f"--set: expected one of {list(worlds.SETS)}, got {ns.set!r}")
    if ns.check:
        print(f"set {ns.set!r}: matches the manifest, hash {worlds.check_set(ns.set, ns.levels, ns.limit)[0]}")
        return
    if ns.write_worlds:
        paths = worlds.save_worlds(worlds.world_set(ns.set, ns.levels, ns.limit), ns.write_worlds)
        print(f"wrote {len(paths)} world files to {ns.write_worlds}")
    o = world_bench.WorldBenchOptions(records=ns.records, set=ns.set, levels=tuple(ns.levels), limit=ns.limit,
                                      controllers=tuple(ns.controllers), suite_records=ns.suite_records,
                                      algos=tuple(ns.algos), seeds=tuple(ns.seeds), max_steps=ns.max_steps,
                                      progress=ns.progress, switch_tuning=ns.switch_tuning)
    if ns.tune_switch:
        _set_threads()
        print(world_bench.tune_switch(o, argv))
        return
    if o.controllers or o.algos or o.seeds or o.suite_records:
        _set_threads()
        world_bench.run_world_bench(o, argv=argv)
    elif not ns.page and not ns.write_worlds:
        raise UsageError("nothing to do: give --controllers, --suite_records with --algos and --seeds, --page or --check")
    if ns.page:
        from torchrl_rnql.bench.world_report import write_page

        _check_files([ns.records])
        print(f"wrote {write_page(ns.records, ns.page)}")


def _remedies(command: str, ns) -> None:
    """``remedies`` and ``robust-remedies``: each run appended to --records, then the table of these runs."""
    import dataclasses
    import json

    from torchrl_rnql.bench import remedies
    from torchrl_rnql.experiments.jsonlines import append_record, read_records

    robust = command == "robust-remedies"
    known = remedies.ROBUST_CONFIGS if robust else remedies.CONFIGS
    unknown = [c for c in ns.configs if c not in known]
    if unknown:
        raise UsageError(f"--configs: unknown {unknown}; choose from {sorted(known)}")
    if robust and ns.env not in remedies.ROBUST_TASKS:
        raise UsageError(f"--env: expected one of {list(remedies.ROBUST_TASKS)}, got {ns.env!r}")
    table = remedies.robust_remedies_table if robust else remedies.remedies_table
    if ns.summarize:
        _check_files([ns.records])
        print(table(read_records(ns.records)))
        return
    if not ns.seeds or min(ns.seeds) < 0 or max(ns.seeds) > 2**32 - 1 or len(set(ns.seeds)) != len(ns.seeds):
        raise UsageError(f"--seeds: expected distinct seeds in [0, 2**32 - 1], got {ns.seeds}")
    if getattr(ns, "num_hidden", None) is not None and ns.num_hidden < 1:
        raise UsageError(f"--num_hidden: must be >= 1, got {ns.num_hidden}")
    batch = ns.frames_per_batch if robust else 1
    if min(ns.frames, ns.eval_every, batch) < 1 or ns.eval_every % batch:
        raise UsageError("--frames, --eval_every and --frames_per_batch must be >= 1, "
                         "--eval_every a multiple of --frames_per_batch")
    _set_threads()
    runs = []
    for name in ns.configs:
        cfg = None if robust else known[name]
        if cfg is not None and ns.num_hidden is not None:
            cfg = dataclasses.replace(cfg, num_hidden=ns.num_hidden)
        for seed in ns.seeds:
            r = (remedies.run_robust_remedy(name, seed, ns.frames, ns.env, ns.eval_every, ns.frames_per_batch) if robust
                 else remedies.run_remedy(cfg, seed, ns.frames, ns.eval_every))
            print(json.dumps({k: v for k, v in r.items() if k not in ("evals", "cfg")}), flush=True)
            append_record(ns.records, r)
            runs.append(r)
    print(table(runs))


def _write_page(runs, ns) -> None:
    from torchrl_rnql.bench import tuning
    from torchrl_rnql.bench.report import write_report

    page = write_report(runs, ns.page, source=ns.records,
                        tuning_dir=tuning.TUNE_DIR if ns.tuning_dir is None else ns.tuning_dir)
    print(f"wrote {page}")


def _known(given, what: str) -> None:
    from torchrl_rnql.bench.tasks import ALGOS, TASKS

    known = ALGOS if what == "algos" else TASKS
    unknown = [x for x in given if x not in known]
    if unknown:
        raise UsageError(f"--{what}: unknown {unknown}; choose from {list(known)}")


def bench_main(argv=None) -> int:
    """``rnql-bench``: run the suite's cells, write its page, tune."""
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    return _run(PROG, _bench_parser, _body(argv), argv)
