"""Records, sweeps, reproduction and the bench command under faults: interrupted and killed runs,
used output folders, corrupt record files, out-of-domain options and paths (docs/reliability.md)."""
import json
import os
import signal
import subprocess
import sys
import time
import warnings

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [os.path.join(ROOT, ".pyroot"), ROOT,
                                                                 os.environ.get("PYTHONPATH")])),
           OMP_NUM_THREADS="1")
BASE = dict(max_train_steps=300, num_hidden=16, init_samples=30, check_every=100_000, success_steps=100)
SWEEP = "import sys; from torchrl_rnql.experiments.cli import sweep_main; sys.exit(sweep_main())"


def _descendants(pid: int) -> set:
    """The pids of every live descendant of ``pid`` (from /proc)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if fields[0] != "Z":
                parents.setdefault(int(fields[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pids) -> set:
    alive = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    alive.add(pid)
        except OSError:
            pass
    return alive


def _wait_for(predicate, timeout: float, proc=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return predicate()
        time.sleep(0.1)
    return False


def _lines(path) -> list:
    return [json.loads(x) for x in open(path).read().splitlines() if x.strip()] if os.path.exists(path) else []


def _cli(code: str, argv, **kw):
    return subprocess.run([sys.executable, "-c", code, *argv], env=ENV, capture_output=True, text=True,
                          timeout=120, **kw)


def _sweep_argv(out, grid, *extra):
    return ["--grid", json.dumps(grid), "--seeds", "[0]", "--base", json.dumps(BASE), "--test_steps", "50",
            "--backend", "local", "--workers", "1", "--learners_per_unit", "1", "--plot", "[]", "--out", str(out),
            *extra]


def _one_line(err: str, start: str) -> bool:
    """stderr ends with one line starting ``start``, with no traceback or warning (progress bars aside)."""
    last = err.strip().splitlines()[-1] if err.strip() else ""
    return last.startswith(start) and "Traceback" not in err and "Warning" not in err


def _same(a: dict, b: dict) -> bool:
    drop = ("wall_s", "train_time_s", "check_time_s")  # timings
    return {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}


# ------------------------------------------------------------------------------------------ sweep options
@pytest.mark.parametrize("argv, message", [
    (["--seeds", "[-1]"], "seeds: a seed must be in [0, 2**32 - 1], got -1"),
    (["--seeds", "[4294967296]"], "seeds: a seed must be in [0, 2**32 - 1], got 4294967296"),
    (["--seeds", "[0, 0]"], "seeds: expected distinct seeds"),
    (["--test_steps", "0"], "test_steps: expected an int >= 1"),
    (["--workers", "0"], "--learners_per_unit and --workers must be >= 1"),
    (["--learners_per_unit", "0"], "--learners_per_unit and --workers must be >= 1"),
    (["--resume", "--overwrite"], "--resume and --overwrite: choose one"),
])
def test_sweep_out_of_domain_options_are_one_line_before_any_work(argv, message, tmp_path, capsys):
    """Case 8 (sweep): seeds outside [0, 2**32-1], repeated seeds, --test_steps 0, --workers 0 and
    --learners_per_unit 0 are one line and exit 2; nothing is written under --out."""
    from torchrl_rnql.experiments.cli import sweep_main

    with pytest.raises(SystemExit) as exc:
        sweep_main(["--grid", "{alpha: [1.0]}", "--backend", "local", *argv, "--out", str(tmp_path / "o")])
    code = exc.value.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("world, message", [
    ("open", "world 'open': a avoidance cell is tested from the starts ['nav_1', 'nav_2', 'nav_3', 'nav_4']"),
    ("../../x", "world '../../x': "),
])
def test_sweep_cell_whose_world_cannot_be_tested_is_refused_naming_the_world(world, message, tmp_path, capsys):
    """Cases 4 and 9 (sweep): a cell whose world has no nav_* starts (before: trained and stored as a
    finished cell with no test runs), or a world that is no world (a path out of --out), is refused at
    cell validation: one line naming the world, exit 2, nothing written."""
    from torchrl_rnql.experiments.cli import sweep_main

    with pytest.raises(SystemExit) as exc:
        sweep_main(["--grid", json.dumps({"world": [world]}), "--seeds", "[0]", "--backend", "local",
                    "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "o").exists() and not (tmp_path.parent / "x").exists()


# ------------------------------------------------------------------------------------- sweep: used --out
def _fake_execute(calls):
    """sweep._execute without training: one made-up record per cell (the records layer is what is tested)."""
    def execute(units, root, *args):
        for unit in units:
            calls.extend(unit)
            yield [{"key": c["key"], "config": c["config"], "converged": True, "train_steps": 1, "wall_s": 0.0,
                    "tests": {"nav_1": {"outcome": "reached", "steps": 1}}} for c in unit]
    return execute


def test_sweep_into_a_used_out_is_refused_and_resume_checks_the_spec(tmp_path, monkeypatch):
    """Case 3 (sweep): a fresh sweep into an --out holding records is refused (ConfigError, the CLI's
    one line) and leaves them; --resume runs only the missing cells; a resume with other base options
    or --test_steps is refused naming the option; --overwrite replaces the records."""
    import torchrl_rnql.experiments.sweep as sweep
    from torchrl_rnql.experiments.config import ConfigError

    calls = []
    monkeypatch.setattr(sweep, "_execute", _fake_execute(calls))
    spec = sweep.SweepSpec(grid={"alpha": [0.3, 1.0]}, seeds=[0], base=BASE)
    quiet = dict(progress=False, log=lambda *_: None)
    sweep.run_sweep(spec, tmp_path, backend="local", **quiet)
    before = (tmp_path / "results.jsonl").read_bytes()
    assert len(before.splitlines()) == 2 and len(calls) == 2
    with pytest.raises(ConfigError, match="holds another sweep's records.*--resume.*--overwrite"):
        sweep.run_sweep(spec, tmp_path, backend="local", **quiet)
    assert (tmp_path / "results.jsonl").read_bytes() == before
    with pytest.raises(ConfigError, match="--base max_train_steps=300, not 400"):
        sweep.run_sweep(sweep.SweepSpec(grid=spec.grid, seeds=[0], base={**BASE, "max_train_steps": 400}),
                        tmp_path, backend="local", resume=True, **quiet)
    with pytest.raises(ConfigError, match="--test_steps None, not 7"):
        sweep.run_sweep(sweep.SweepSpec(grid=spec.grid, seeds=[0], base=BASE, test_steps=7), tmp_path,
                        backend="local", resume=True, **quiet)
    assert (tmp_path / "results.jsonl").read_bytes() == before
    more = sweep.SweepSpec(grid={"alpha": [0.3, 1.0, 3.0]}, seeds=[0], base=BASE)  # a resume may add values
    assert len(sweep.run_sweep(more, tmp_path, backend="local", resume=True, **quiet)) == 3 and len(calls) == 3
    assert (tmp_path / "results.jsonl").read_bytes().startswith(before)
    assert len(sweep.run_sweep(spec, tmp_path, backend="local", overwrite=True, **quiet)) == 2
    assert len(calls) == 5 and len(_lines(tmp_path / "results.jsonl")) == 2


def test_sweep_overwrite_killed_before_its_first_record_leaves_whole_or_empty_records(tmp_path, monkeypatch):
    """Case 3 (sweep --overwrite): the old records are replaced by one rename, never half-deleted: a
    writer that fails mid-replacement leaves them whole."""
    import rnql_envs

    import torchrl_rnql.experiments.sweep as sweep

    monkeypatch.setattr(sweep, "_execute", _fake_execute([]))
    spec = sweep.SweepSpec(grid={"alpha": [0.3, 1.0]}, seeds=[0], base=BASE)
    sweep.run_sweep(spec, tmp_path, backend="local", progress=False, log=lambda *_: None)
    before = (tmp_path / "results.jsonl").read_bytes()
    real = rnql_envs.atomic_write

    def dies(path, data):  # the kill lands while the replacement is being written
        def write(f):
            raise KeyboardInterrupt
        return real(path, write)

    import torchrl_rnql.experiments.checkpoints as checkpoints

    monkeypatch.setattr(checkpoints, "atomic_write", dies)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, tmp_path, backend="local", overwrite=True, progress=False, log=lambda *_: None)
    assert (tmp_path / "results.jsonl").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.jsonl", "sweep.json"]


# ---------------------------------------------------------------------------------- sweep: corrupt records
@pytest.mark.parametrize("bad", ["garbage", "{}", "", "[1, 2]", '{"key": 3, "config": {}}'])
def test_sweep_results_with_a_corrupt_line_in_the_middle_skip_it_naming_the_line(bad, tmp_path):
    """Case 5 (sweep): a garbage, {}, blank, non-object or keyless line in the middle of results.jsonl
    (before: KeyError/TypeError tracebacks for {} and [1, 2]) is skipped with a warning naming the
    file and the line; the records around it are read."""
    from torchrl_rnql.experiments.sweep import read_results

    good = {"config": {}, "converged": True, "train_steps": 1, "tests": {}}
    path = tmp_path / "results.jsonl"
    path.write_text("\n".join([json.dumps({"key": "a", **good}), bad, json.dumps({"key": "b", **good})]) + "\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert sorted(read_results(path)) == ["a", "b"]
    messages = [str(w.message) for w in caught]
    if bad:
        assert len(messages) == 1 and f"{path}: line 2 " in messages[0], messages
    else:
        assert messages == []


def test_sweep_start_up_never_rewrites_the_records(tmp_path, monkeypatch):
    """Case 1 (sweep): a resumed sweep killed at start-up leaves results.jsonl as it was: the same
    file (inode) and bytes; records are only appended (experiments.jsonlines)."""
    import torchrl_rnql.experiments.sweep as sweep

    monkeypatch.setattr(sweep, "_execute", _fake_execute([]))
    spec = sweep.SweepSpec(grid={"alpha": [0.3, 1.0]}, seeds=[0], base=BASE)
    sweep.run_sweep(spec, tmp_path, backend="local", progress=False, log=lambda *_: None)
    path = tmp_path / "results.jsonl"
    before, inode = path.read_bytes(), path.stat().st_ino

    def killed(*args):
        raise KeyboardInterrupt
        yield

    monkeypatch.setattr(sweep, "_execute", killed)
    bigger = sweep.SweepSpec(grid={"alpha": [0.3, 1.0, 3.0]}, seeds=[0], base=BASE)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(bigger, tmp_path, backend="local", resume=True, progress=False, log=lambda *_: None)
    assert path.read_bytes() == before and path.stat().st_ino == inode


# --------------------------------------------------------------------------------- sweep: signals, kills
def _start_sweep(out, grid):
    return subprocess.Popen([sys.executable, "-c", SWEEP, *_sweep_argv(out, grid)], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


LONG_GRID = {"max_train_steps": [300, 200_000]}  # the second cell trains far longer than the test waits


@pytest.mark.integration
@pytest.mark.parametrize("signum", [pytest.param(signal.SIGINT, marks=pytest.mark.slow), signal.SIGTERM,
                                    pytest.param(signal.SIGHUP, marks=pytest.mark.slow)])
def test_signalled_sweep_keeps_its_records_exits_128_plus_signal_and_stops_its_workers(signum, tmp_path):
    """Case 7 (rnql-sweep --backend local): SIGINT, SIGTERM or SIGHUP while a cell trains: the finished
    cell's record stays, one line on stderr, exit 130/143/129, the worker processes are gone within
    a few seconds (before: SIGTERM and SIGHUP killed the driver and left the worker running)."""
    out = tmp_path / "o"
    proc = _start_sweep(out, LONG_GRID)
    try:
        assert _wait_for(lambda: len(_lines(out / "results.jsonl")) >= 1, 60, proc), proc.communicate()
        workers = _descendants(proc.pid)
        assert workers
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signum, err
    assert _one_line(err, "rnql-sweep: interrupted (stopped by ") and "continue with --resume" in err
    assert [r["config"]["max_train_steps"] for r in _lines(out / "results.jsonl")] == [300]
    assert _wait_for(lambda: not _alive(workers), 5), _alive(workers)


@pytest.mark.integration
def test_sigkilled_sweep_driver_takes_its_workers_with_it(tmp_path):
    """Case 6 (rnql-sweep --backend local): a SIGKILLed driver runs no cleanup; its worker (before:
    orphaned with PPID 1 and blocked forever) ends within a few seconds (PR_SET_PDEATHSIG, or the
    parent-polling thread of experiments.signals.die_with_parent)."""
    out = tmp_path / "o"
    proc = _start_sweep(out, LONG_GRID)
    try:
        assert _wait_for(lambda: len(_lines(out / "results.jsonl")) >= 1, 60, proc), proc.communicate()
        workers = _descendants(proc.pid)
        assert workers
        proc.kill()
        proc.wait(10)
        assert _wait_for(lambda: not _alive(workers), 5), _alive(workers)
    finally:
        proc.kill()
        for pid in _alive(_descendants(proc.pid)):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_interrupted_sweep_resumed_gives_the_records_of_an_uninterrupted_one(tmp_path):
    """Case 7 (rnql-sweep --resume): a sweep stopped by SIGTERM after its first cell, run again with
    --resume, runs only the other cells and ends with the records an uninterrupted sweep writes."""
    grid = {"max_train_steps": [300, 6000]}
    out = tmp_path / "o"
    proc = _start_sweep(out, grid)
    try:
        assert _wait_for(lambda: len(_lines(out / "results.jsonl")) >= 1, 60, proc), proc.communicate()
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
    finally:
        proc.kill()
    if proc.returncode != 143:  # the second cell finished first: nothing was left to resume
        pytest.fail(f"the sweep ended with {proc.returncode} before SIGTERM stopped it")
    assert len(_lines(out / "results.jsonl")) == 1
    again = _cli(SWEEP, _sweep_argv(out, grid, "--resume"))
    assert again.returncode == 0, again.stderr
    fresh = _cli(SWEEP, _sweep_argv(tmp_path / "fresh", grid))
    assert fresh.returncode == 0, fresh.stderr
    resumed = {r["key"]: r for r in _lines(out / "results.jsonl")}
    whole = {r["key"]: r for r in _lines(tmp_path / "fresh" / "results.jsonl")}
    assert len(resumed) == 2 and sorted(resumed) == sorted(whole)
    assert all(_same(resumed[k], whole[k]) for k in whole)


# ------------------------------------------------------------------------------------------- rnql-reproduce
TINY = dict(trials=1, avoidance_steps=300, goal_steps=300, success_steps=200, goal_check_steps=100, nav_steps=100,
            check_every=100, num_hidden=10, tuned=False)
REPRODUCE = ("import sys; import torchrl_rnql.experiments.protocol as P, torchrl_rnql.experiments.reproduction as R; "
             f"R.QUICK = P.Protocol(**{TINY!r}); "
             "from torchrl_rnql.experiments.cli import reproduce_main; sys.exit(reproduce_main())")


def _reproduce_cli(argv, capsys):
    from torchrl_rnql.experiments.cli import reproduce_main

    try:
        code = reproduce_main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture
def committed_records(tmp_path):
    """A copy of the committed records folder (docs/results), to corrupt."""
    import shutil

    folder = tmp_path / "results"
    shutil.copytree(os.path.join(ROOT, "docs", "results"), folder)
    return folder


@pytest.mark.parametrize("name, text, message", [
    ("trials.jsonl", "", "trials.jsonl: no trial records (an interrupted run?)"),
    ("trials.jsonl", "TORN", "trials.jsonl: line 3 is not a complete JSON record"),
    ("trials.jsonl", "{}", "trials.jsonl: line 3 is not a record with kind, algo, seed"),
    ("navigation.json", "", "navigation.json: not JSON"),
    ("navigation.json", "garbage", "navigation.json: not JSON"),
    ("navigation.json", "{}", "navigation.json: expected a JSON list, got dict"),
    ("run.json", "", "run.json: not JSON"),
    ("run.json", "[]", "run.json: expected a JSON object, got list"),
    ("run.json", '{"schema": 1}', "run.json: not a run record (no protocol, wall_s, units)"),
])
def test_from_trials_with_corrupt_or_empty_records_is_one_line_naming_the_file(name, text, message, committed_records,
                                                                             tmp_path, capsys):
    """Cases 2 and 5 (rnql-reproduce --from_trials): an emptied trials.jsonl (before: a 0-trial page and
    exit 0), a torn or keyless trials line, an empty or garbage navigation.json or run.json (before: a
    JSONDecodeError naming no file) are one line naming the file (and the line), exit 2; no page."""
    path = committed_records / name
    if name == "trials.jsonl" and text:
        lines = path.read_text().splitlines()
        path.write_text("\n".join(lines[:2] + [text] + lines[2:]) + "\n")
    else:
        path.write_text(text)
    code, err = _reproduce_cli(["--from_trials", "--out", str(committed_records), "--page",
                                str(tmp_path / "page.md")], capsys)
    assert code == 2 and err.count("\n") == 1 and message in err and str(committed_records) in err, err
    assert not (tmp_path / "page.md").exists()


@pytest.mark.parametrize("argv, message", [
    (["--trials", "0"], "--trials: must be >= 1, got 0"),
    (["--workers", "0"], "--workers: must be >= 1, got 0"),
    (["--resume", "--overwrite"], "--resume and --overwrite: choose one"),
    (["--from_trials", "--resume"], "--from_trials trains nothing: --resume and --overwrite do not apply"),
])
def test_reproduce_out_of_domain_options_are_one_line_before_any_work(argv, message, tmp_path, capsys):
    """Case 8 (rnql-reproduce): --trials 0, --workers 0, --resume with --overwrite, --from_trials with
    --resume are one line, exit 2, before anything is written."""
    out = tmp_path / "o"
    if "--from_trials" in argv:
        out.mkdir()
        (out / "run.json").write_text("{}")
    code, err = _reproduce_cli(["--quick", *argv, "--out", str(out)] if "--from_trials" not in argv
                               else [*argv, "--out", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists() or sorted(p.name for p in out.iterdir()) == ["run.json"]


def test_reproduce_into_a_used_out_is_refused_and_resume_checks_the_protocol(tmp_path, capsys):
    """Cases 2 and 3 (rnql-reproduce): a fresh run into an --out holding a run's records (before: its
    trials.jsonl emptied at start) is refused with one line, exit 2, the records untouched; --resume
    with another protocol (--trials) is refused naming it; --resume with no run is refused."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "protocol.json").write_text(json.dumps({"trials": 2}))
    (out / "trials.jsonl").write_text('{"kind": "avoidance"}\n')
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, err = _reproduce_cli(["--quick", "--workers", "1", "--out", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and "holds another run's records" in err and "--resume" in err, err
    code, err = _reproduce_cli(["--quick", "--trials", "3", "--workers", "1", "--resume", "--out", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and "protocol " in err and "(--quick and --trials must be the run's)" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    code, err = _reproduce_cli(["--quick", "--resume", "--out", str(tmp_path / "none")], capsys)
    assert code == 2 and "--resume: no run to continue" in err and not (tmp_path / "none").exists()


def _start_reproduce(out, *extra):
    return subprocess.Popen([sys.executable, "-c", REPRODUCE, "--quick", "--workers", "1", "--out", str(out), *extra],
                            env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, cwd=str(out.parent))


@pytest.mark.integration
@pytest.mark.slow  # about 30 s on 2 busy cores: the first trial of a tiny run
def test_signalled_reproduce_keeps_its_trials_exits_143_and_resumes(tmp_path):
    """Case 7 (rnql-reproduce): SIGTERM after the first trials: those stay in trials.jsonl, one line,
    exit 143, the workers gone within seconds; --from_trials then is one line, exit 2 (no page from
    a partial run); a fresh run into that --out is refused."""
    out = tmp_path / "o"
    proc = _start_reproduce(out)
    try:
        assert _wait_for(lambda: len(_lines(out / "trials.jsonl")) >= 1, 90, proc), proc.communicate()
        workers = _descendants(proc.pid)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert _one_line(err, "rnql-reproduce: interrupted (stopped by SIGTERM)") and "--resume" in err
    kept = _lines(out / "trials.jsonl")
    assert kept and not (out / "run.json").exists()
    assert _wait_for(lambda: not _alive(workers), 5), _alive(workers)
    again = _cli(REPRODUCE, ["--from_trials", "--out", str(out)])
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "run.json is missing" in again.stderr
    again = _cli(REPRODUCE, ["--quick", "--out", str(out)])
    assert again.returncode == 2 and "holds another run's records" in again.stderr
    assert _lines(out / "trials.jsonl") == kept


@pytest.mark.slow
def test_interrupted_reproduce_resumed_gives_the_trials_of_an_uninterrupted_run(tmp_path):
    """Case 7 (rnql-reproduce --resume): a run stopped by SIGTERM, resumed, ends with the trials and
    navigation an uninterrupted run records (timings aside), its finished trials not run again."""
    out = tmp_path / "o"
    proc = _start_reproduce(out)
    try:
        assert _wait_for(lambda: len(_lines(out / "trials.jsonl")) >= 1, 90, proc), proc.communicate()
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 143
    kept = _lines(out / "trials.jsonl")
    resumed = _cli(REPRODUCE, ["--quick", "--workers", "1", "--resume", "--out", str(out)], cwd=str(tmp_path))
    assert resumed.returncode == 0, resumed.stderr
    assert _lines(out / "trials.jsonl")[:len(kept)] == kept  # appended after, not rewritten
    fresh = _cli(REPRODUCE, ["--quick", "--workers", "1", "--out", str(tmp_path / "fresh")], cwd=str(tmp_path))
    assert fresh.returncode == 0, fresh.stderr

    def trials(folder):
        return {(r["kind"], r["algo"], r["seed"]): r for r in _lines(folder / "trials.jsonl")}

    a, b = trials(out), trials(tmp_path / "fresh")
    assert sorted(a) == sorted(b) and all(_same(a[k], b[k]) for k in b)
    assert json.loads((out / "navigation.json").read_text()) == json.loads((tmp_path / "fresh" / "navigation.json").read_text())


# ------------------------------------------------------------------------------------------------ rnql-bench
BENCH = "import sys; from torchrl_rnql.bench.cli import bench_main; sys.exit(bench_main())"


@pytest.mark.parametrize("argv, message", [
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "4294967296"],
     "--seeds: expected distinct seeds in [0, 2**32 - 1], got [4294967296]"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "-1"], "--seeds: expected distinct seeds"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "0", "--frames", "0"], "--frames: must be >= 1"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "0", "--eval_every", "0"],
     "--eval_every: must be >= 1"),
    (["remedies", "--seeds", "4294967296"], "--seeds: expected distinct seeds in [0, 2**32 - 1]"),
    (["remedies", "--num_hidden", "0"], "--num_hidden: must be >= 1, got 0"),
    (["robust-remedies", "--seeds", "-3"], "--seeds: expected distinct seeds in [0, 2**32 - 1]"),
])
def test_bench_out_of_domain_options_are_one_line_before_any_work(argv, message, tmp_path, capsys):
    """Case 8 (rnql-bench): seeds outside [0, 2**32-1] (before: a seed > 2**32-1 reached the runs),
    frames and evaluation periods < 1, --num_hidden 0: one line, exit 2, no record file."""
    from torchrl_rnql.bench.cli import bench_main

    records = tmp_path / "r.jsonl"
    try:
        code = bench_main([*argv, "--records", str(records)])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not records.exists()


def test_bench_record_file_with_a_corrupt_line_names_the_file_and_the_line(tmp_path, capsys):
    """Case 5 (rnql-bench): a torn line in the middle of --records is skipped with a warning naming the
    file and the line; a JSON line that is not a run record ({}) is one line naming the file and
    the line (before: "record N", counting the records read, not the file's lines), exit 2."""
    from torchrl_rnql.bench.cli import bench_main
    from torchrl_rnql.bench.records import load_records

    run = {"task": "CartPole-v1", "algo": "rnql", "seed": 0}
    path = tmp_path / "r.jsonl"
    path.write_text(json.dumps(run) + "\nTORN\n" + json.dumps({**run, "seed": 1}) + "\n")
    with pytest.warns(RuntimeWarning, match=r"r.jsonl: line 2 is not a complete JSON record"):
        assert [r["seed"] for r in load_records(path)] == [0, 1]
    path.write_text(json.dumps(run) + "\nTORN\n{}\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            code = bench_main(["report", "--records", str(path), "--page", str(tmp_path / "p.md")])
        except SystemExit as exc:
            code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"{path}: line 3 is not a run record" in err, err


@pytest.mark.integration
@pytest.mark.slow  # about 50 s on 2 busy cores (gym imports and the two commands)
def test_signalled_bench_run_keeps_its_records_exits_129_and_the_same_command_finishes(tmp_path):
    """Case 7 (rnql-bench run): SIGHUP between two runs' records (before: killed by the signal, exit
    -1, no message): the finished runs stay, one line, exit 129; the same command again runs only
    the missing seeds and ends with every seed's record once."""
    records = tmp_path / "r.jsonl"
    argv = ["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--per_seed", "--seeds", *map(str, range(8)),
            "--frames", "200", "--eval_every", "100", "--progress", "false", "--records", str(records)]
    proc = subprocess.Popen([sys.executable, "-c", BENCH, *argv], env=ENV, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        assert _wait_for(lambda: len(_lines(records)) >= 1, 60, proc), proc.communicate()
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 129, err
    assert _one_line(err, "rnql-bench: interrupted (stopped by SIGHUP)") and "the same command runs the missing" in err
    kept = _lines(records)
    assert 1 <= len(kept) < 8
    again = _cli(BENCH, argv[:-2] + ["--seeds", *map(str, range(len(kept) + 1)), "--records", str(records)])
    assert again.returncode == 0, again.stderr
    assert [r["seed"] for r in _lines(records)] == list(range(len(kept) + 1)) and _lines(records)[:len(kept)] == kept


# ----------------------------------------------------------------------------------------------- sensitivity
def test_sensitivity_start_up_never_rewrites_its_records(tmp_path, monkeypatch):
    """Case 1 (experiments.sensitivity): a study stopped at start-up leaves its records file as it was
    (before: rewritten by write_text at start-up, not atomically: a kill there left it truncated; here
    the torn last line shows the rewrite)."""
    import contextlib

    import torchrl_rnql.experiments.signals as signals
    from torchrl_rnql.experiments import sensitivity as S

    path = tmp_path / "sens.jsonl"
    record = {"init": "lsqi", "num_hidden": 6, "init_samples": 3, "seed": 0, "converged": True, "train_steps": 1,
              "failure": "", "collisions": 0}
    path.write_text(json.dumps(record) + '\n{"init": "lsqi", "num_hid')
    before = path.read_bytes()

    @contextlib.contextmanager
    def killed(workers):
        raise KeyboardInterrupt
        yield

    monkeypatch.setattr(signals, "worker_pool", killed)
    with pytest.raises(KeyboardInterrupt), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        S.run_sensitivity(path, out=tmp_path / "m", seeds=[0], workers=1, hidden=[6, 10], multiples=[0.5],
                          progress=False, log=lambda *_: None)
    assert path.read_bytes() == before


@pytest.mark.integration
def test_an_unguarded_script_starting_workers_is_told_about_the_guard(tmp_path):
    """Case: run_sweep from a script without ``if __name__ == "__main__":`` ended in a bare
    BrokenProcessPool (each spawned worker re-ran the script's top level)."""
    script = tmp_path / "unguarded.py"
    script.write_text("from torchrl_rnql.experiments.sweep import SweepSpec, run_sweep\n"
                      "spec = SweepSpec(grid={'alpha': [0.5]}, seeds=[1000], base={'max_train_steps': 50,\n"
                      "    'init_samples': 20, 'num_hidden': 8, 'progress': False, 'tensorboard': False})\n"
                      f"run_sweep(spec, {str(tmp_path / 'out')!r}, backend='local', workers=1)\n")
    proc = subprocess.run([sys.executable, str(script)], env=ENV, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 1
    assert 'put it under `if __name__ == "__main__":`' in proc.stderr.strip().splitlines()[-1]
