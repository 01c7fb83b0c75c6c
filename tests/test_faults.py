"""The fault suite of docs/reliability.md ("Faults and bad input"): one test per case, training runs.

Signals and kills use a real ``rnql-train`` subprocess; a full or read-only filesystem is a small
tmpfs where the test may mount one (root), skipped otherwise with the reason.
"""
import contextlib
import os
import pathlib
import signal
import stat
import subprocess
import sys
import time

import pytest
import torch

from torchrl_rnql.experiments.checkpoints import CheckpointError, OutputError, load_module, save_module
from torchrl_rnql.experiments.cli import train_main
from torchrl_rnql.experiments.config import make_config
from torchrl_rnql.experiments.run_state import load_run_state
from torchrl_rnql.experiments.training import TrainingInterrupted, state_path_for, train
from torchrl_rnql.exploration import BatchedBoltzmann

RUN = dict(num_hidden=12, init_samples=30, max_train_steps=600, check_every=10_000, progress=False,
           tensorboard=False, checkpoint_every=200)
ARGS = ["--num_hidden", "12", "--init_samples", "30", "--max_train_steps", "1500", "--check_every", "100000",
        "--progress", "false", "--tensorboard", "false", "--checkpoint_every", "500", "--seed", "3"]
RUN_NAME = "avoidance_rnql_lsqi_seed3"


def _cli(*args):
    return [str(pathlib.Path(sys.executable).parent / "rnql-train"), *args]


def _one_line_error(capsys, argv, match):
    """``rnql-train argv`` fails before any work with one line on stderr and exit status 2."""
    with pytest.raises(SystemExit) as info:
        train_main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2
    assert err.count("\n") == 1 and err.startswith("rnql-train: error: ") and "Traceback" not in err
    assert match in err, err
    return err


def _interrupt_at(monkeypatch, step, signum=signal.SIGINT):
    real = BatchedBoltzmann.step  # the training loop's exploration (train is train_batch with N = 1)

    def step_and_maybe_interrupt(self, frames=1, active=None):
        real(self, frames, active)
        if int(self.frames[0]) == step:
            os.kill(os.getpid(), signum)

    monkeypatch.setattr(BatchedBoltzmann, "step", step_and_maybe_interrupt)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run of ARGS (the module every interrupted-and-resumed run must equal)."""
    out = tmp_path_factory.mktemp("reference")
    subprocess.run(_cli(*ARGS, "--out", str(out)), check=True, capture_output=True)
    return load_module(out / f"{RUN_NAME}.pt")[0]


def _wait_for_state(path, proc, min_steps, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the run ended early: {proc.stderr.read()}")
        with contextlib.suppress(CheckpointError, FileNotFoundError):
            if path.exists() and load_run_state(path)["counters"]["steps"] >= min_steps:
                return
        time.sleep(0.05)
    raise AssertionError("no state file in time")


# ----------------------------------------------------------------------------------------- signals
@pytest.mark.integration
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_save_the_state_and_resume_bit_for_bit(tmp_path, reference, signum):
    """Case: SIGTERM at step ~1,500 exited 143 and saved nothing (the state held the last checkpoint)."""
    proc = subprocess.Popen(_cli(*ARGS, "--out", str(tmp_path)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    state = tmp_path / f"{RUN_NAME}.state.pt"
    _wait_for_state(state, proc, 500)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum
    assert err.strip().count("\n") == 0 and "--resume" in err and signal.Signals(signum).name in err
    steps = load_run_state(state)["counters"]["steps"]
    assert f"after {steps} learning steps" in err  # saved at the step it stopped, not at the last checkpoint
    if signum == signal.SIGHUP:
        return  # the same save as SIGTERM's; the resume is checked once, below, for SIGTERM
    done = subprocess.run(_cli("--resume", str(state)), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    resumed, meta = load_module(tmp_path / f"{RUN_NAME}.pt")
    assert meta["train_steps"] == 1500
    for (name, a), b in zip(resumed.state_dict().items(), reference.state_dict().values()):
        assert torch.equal(a, b), name
    assert not state.exists()


def test_a_signal_in_process_raises_training_interrupted_with_its_signal(tmp_path, monkeypatch):
    """Case: only SIGINT was caught in-process; SIGTERM killed a notebook's or a worker's run unsaved."""
    cfg = make_config(**RUN, seed=1)
    _interrupt_at(monkeypatch, 333, signal.SIGTERM)
    with pytest.raises(TrainingInterrupted) as info:
        train(cfg, tmp_path)
    assert info.value.signum == signal.SIGTERM and info.value.exit_status == 143 and info.value.steps == 333
    assert load_run_state(info.value.state_path)["counters"]["steps"] == 333
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handlers are given back


@pytest.mark.integration
def test_a_dqn_run_stopped_by_sigterm_resumes_from_the_command_line(tmp_path):
    """Case: rnql-train --algo dqn (trained by train_batch) kept no resumable state: SIGTERM lost the run."""
    args = ["--algo", "dqn", "--max_train_steps", "1000", "--check_every", "100000", "--checkpoint_every", "300",
            "--progress", "false", "--tensorboard", "false", "--out", str(tmp_path)]
    proc = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    state = tmp_path / "avoidance_dqn_seed0.state.pt"
    _wait_for_state(state, proc, 300)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().count("\n") == 0 and f"--resume {state}" in err and "Traceback" not in err
    done = subprocess.run(_cli("--resume", str(state)), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert load_module(tmp_path / "avoidance_dqn_seed0.pt")[1]["train_steps"] == 1000 and not state.exists()


@pytest.mark.parametrize("algo, preset", [("dqn", "none"), ("rnql", "robust")])
def test_a_batch_resumes_bit_for_bit(tmp_path, monkeypatch, algo, preset):
    """Case: a batch of learners (train_batch: DQN, the robust preset, any N seeds) had no resumable state."""
    from torchrl_rnql.experiments.batched_training import train_batch
    from torchrl_rnql.vector_env import SeededVectorEnv

    kw = dict(algo=algo, preset=preset, max_train_steps=600, check_every=200, progress=False, tensorboard=False,
              checkpoint_every=250, batch_size=32, replay_size=400)
    cfgs = [make_config(**kw, seed=s) for s in (3, 4)]
    reference = train_batch(cfgs, tmp_path / "ref")
    real, calls = SeededVectorEnv.step_and_maybe_reset, [0]

    def step_and_maybe_interrupt(self, td):
        calls[0] += 1
        if calls[0] == 377:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(self, td)

    monkeypatch.setattr(SeededVectorEnv, "step_and_maybe_reset", step_and_maybe_interrupt)
    with pytest.raises(TrainingInterrupted) as info:
        train_batch(cfgs, tmp_path / "run")
    monkeypatch.undo()
    assert info.value.steps == 377 and load_run_state(info.value.state_path)["actions"].shape == (377, 2)
    with pytest.raises(OutputError, match="already exists"):  # a fresh batch does not replace it
        train_batch(cfgs, tmp_path / "run")
    resumed = train_batch(cfgs, tmp_path / "run", resume=info.value.state_path)
    for a, b in zip(reference, resumed):
        assert (a.train_steps, a.converged, a.collisions, a.episodes, a.learning_curve) == \
               (b.train_steps, b.converged, b.collisions, b.episodes, b.learning_curve)
        for (name, x), y in zip(a.net.state_dict().items(), b.net.state_dict().values()):
            assert torch.equal(x, y), name
    assert not info.value.state_path.exists()


# ------------------------------------------------------------------------------------ overwriting
def test_a_fresh_run_never_replaces_an_interrupted_runs_state(tmp_path, monkeypatch, capsys):
    """Case: a new run (another --num_hidden) into the --out of an interrupted run overwrote its state
    file, then deleted it; the printed "continue with" command then failed."""
    cfg = make_config(**RUN, seed=3)
    _interrupt_at(monkeypatch, 250)
    with pytest.raises(TrainingInterrupted) as info:
        train(cfg, tmp_path)
    monkeypatch.undo()
    before = info.value.state_path.read_bytes()
    err = _one_line_error(capsys, ["--seed", "3", "--num_hidden", "13", "--out", str(tmp_path), "--progress", "false"],
                          "already exists")
    assert f"--resume {info.value.state_path}" in err and "--overwrite" in err
    assert info.value.state_path.read_bytes() == before
    with pytest.raises(OutputError):
        train(make_config(**{**RUN, "num_hidden": 13}, seed=3), tmp_path)
    assert info.value.state_path.read_bytes() == before
    result = train(make_config(**{**RUN, "max_train_steps": 50}, seed=3), tmp_path, overwrite=True)
    assert result.train_steps == 50 and not info.value.state_path.exists()


def test_a_fresh_run_never_replaces_a_finished_module(tmp_path, capsys):
    """Case: rerunning rnql-train into the same --out silently replaced the earlier module."""
    argv = ["--max_train_steps", "40", "--init_samples", "20", "--num_hidden", "8", "--out", str(tmp_path),
            "--progress", "false", "--tensorboard", "false"]
    assert train_main(argv) == 0
    module = tmp_path / "avoidance_rnql_lsqi_seed0.pt"
    before = module.read_bytes()
    capsys.readouterr()
    _one_line_error(capsys, argv, "already exists")
    assert module.read_bytes() == before
    assert train_main([*argv, "--overwrite"]) == 0


# ------------------------------------------------------------------------------ unwritable --out
def test_an_out_that_is_a_file_is_refused_before_training(tmp_path, capsys):
    """Case: --out naming an existing file trained, then a traceback at save: the module was lost."""
    target = tmp_path / "a_file"
    target.write_text("x")
    _one_line_error(capsys, ["--out", str(target), "--progress", "false"], "is a file, not a folder")


@contextlib.contextmanager
def _tmpfs(path, options):
    """A small tmpfs at ``path`` (root only); skip the test, with the reason, where it cannot be mounted."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (a full or read-only filesystem cannot be made otherwise)")
    path.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=True)


def test_a_read_only_out_is_refused_before_training(tmp_path, capsys):
    """Case: a read-only --out trained, then a traceback at save: the module was lost."""
    with _tmpfs(tmp_path / "ro", "ro,size=64k") as folder:
        _one_line_error(capsys, ["--out", str(folder), "--progress", "false"], "cannot be written")


def test_a_full_disk_mid_run_is_one_line_and_keeps_the_last_good_state(tmp_path, capsys):
    """Case: --out on a full filesystem (64 KiB tmpfs) died at the first checkpoint with
    "enforce fail ... unexpected pos" (a traceback)."""
    with _tmpfs(tmp_path / "full", "size=64k") as folder:
        argv = ["--num_hidden", "40", "--init_samples", "30", "--max_train_steps", "3000", "--check_every", "100000",
                "--checkpoint_every", "100", "--progress", "false", "--tensorboard", "false", "--out", str(folder)]
        (folder / "ballast").write_bytes(b"\0" * 20_000)  # leave room for a state or two, not for many
        with pytest.raises(SystemExit) as info:
            train_main(argv)
        err = capsys.readouterr().err
        assert info.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err
        assert "could not write" in err
        state = folder / "avoidance_rnql_lsqi_seed0.state.pt"
        if "the last good state is" in err:
            assert load_run_state(state)["counters"]["steps"] > 0  # the last good one, whole
        assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]  # no temporary left


def test_a_failing_state_write_names_the_last_good_state(tmp_path, monkeypatch):
    """Case: a checkpoint write that fails (disk full) mid-run: one error naming the last good state."""
    import torchrl_rnql.experiments.run_state as run_state

    real, calls = run_state.atomic_write_bytes, []

    def fail_the_third(path, write):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        real(path, write)

    monkeypatch.setattr(run_state, "atomic_write_bytes", fail_the_third)
    with pytest.raises(OutputError, match=r"at learning step 600: .*No space left on device; the last good state "
                                          r"is .*\(step 400\)"):
        train(make_config(**{**RUN, "max_train_steps": 1000}, seed=2), tmp_path)
    assert load_run_state(state_path_for(make_config(**RUN, seed=2), tmp_path))["counters"]["steps"] == 400


# --------------------------------------------------------------------------------- state files
@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """An interrupted run's state file (step 250 of RUN, seed 5)."""
    out = tmp_path_factory.mktemp("interrupted")
    mp = pytest.MonkeyPatch()
    _interrupt_at(mp, 250)
    try:
        with pytest.raises(TrainingInterrupted) as info:
            train(make_config(**RUN, seed=5), out)
    finally:
        mp.undo()
    return info.value.state_path


def _edited(src, dst, edit):
    state = torch.load(src, weights_only=True)
    edit(state)
    torch.save(state, dst)
    return dst


@pytest.mark.parametrize("edit, match", [
    (lambda s: s["loss"].__setitem__(next(k for k in s["loss"] if k.endswith("beta")),
                                     s["loss"][next(k for k in s["loss"] if k.endswith("beta"))] * float("nan")),
     "beta contains NaN or inf"),
    (lambda s: s["exploration"].__setitem__("temperature", torch.tensor(float("nan"), dtype=torch.float64)),
     "exploration.temperature contains NaN or inf"),
    (lambda s: s.__setitem__("actions", s["actions"][:100]), "100 actions are recorded for 250 learning steps"),
    (lambda s: s["counters"].__setitem__("steps", -5), "counters.steps must be an int >= 0, got -5"),
    (lambda s: s["counters"].__setitem__("steps", 10_000), "exceeds max_train_steps 600"),
    (lambda s: s["actions"].__setitem__(7, 9), "a recorded action is 9, outside the 5 actions"),
    (lambda s: s["config"].__setitem__("alpha", 2.0), "config does not match its recorded SHA-256"),
    (lambda s: s.pop("config_sha256"), "lacks 'config_sha256'"),
])
def test_a_corrupted_state_file_is_refused_naming_the_field(tmp_path, interrupted, edit, match):
    """Cases: a state with a NaN beta or temperature, 100 actions for 758 steps, steps = -5, an action 9 of 5,
    were accepted (then a multinomial traceback, 3,658 steps run, an InvalidActionError traceback)."""
    bad = _edited(interrupted, tmp_path / "bad.state.pt", edit)
    with pytest.raises(CheckpointError, match=match):
        load_run_state(bad)


def test_resume_after_the_world_file_changed_is_refused(tmp_path, monkeypatch):
    """Case: --resume after the world file was edited was accepted; the final beta was off by 8.7."""
    import rnql_envs

    world = tmp_path / "myworld.yaml"
    world.write_text(pathlib.Path(rnql_envs.World.load("simple").source).read_text())
    cfg = make_config(**RUN, seed=6, world=str(world))
    _interrupt_at(monkeypatch, 250)
    with pytest.raises(TrainingInterrupted) as info:
        train(cfg, tmp_path / "run")
    monkeypatch.undo()
    world.write_text(world.read_text() + "\n# an edit\n")
    with pytest.raises(CheckpointError, match="world_sha256: the world file of .* changed"):
        train(cfg, tmp_path / "run", resume=info.value.state_path)


# --------------------------------------------------------------------------------------- options
@pytest.mark.parametrize("argv, match", [
    (["--seed", "-1"], "seed: a seed must be in [0, 2**32 - 1], got -1"),
    (["--seed", "4294967296"], "got 4294967296"),
    (["--seed", "123456789012345678901234"], "got 123456789012345678901234"),
    (["--forgetting", "1e-20"], "forgetting: must be in [0.001, 1], got 1e-20"),
])
def test_out_of_domain_options_are_one_line(tmp_path, capsys, argv, match):
    """Cases: --seed -1, 4294967296 or a 24-digit seed gave tracebacks; --forgetting 1e-20 was accepted,
    then "P is not positive definite" mid-run."""
    _one_line_error(capsys, [*argv, "--out", str(tmp_path)], match)
    assert not any(tmp_path.iterdir())  # refused before anything was written


# ------------------------------------------------------------------------------- files and litter
def test_files_get_the_umask_mode(tmp_path):
    """Case: every .pt, .png, results.md and run.json was written mode 0600, whatever the umask."""
    from rnql_envs import atomic_write

    from torchrl_rnql.modules import OSELMQNet

    for umask, mode in ((0o022, 0o644), (0o077, 0o600), (0o002, 0o664)):
        old = os.umask(umask)
        try:
            path = save_module(tmp_path / f"m{umask:o}.pt", OSELMQNet(in_features=8, num_actions=5, num_hidden=4),
                               task="avoidance", algo="rnql", config={})
            atomic_write(tmp_path / f"t{umask:o}.md", b"text")
        finally:
            os.umask(old)
        assert stat.S_IMODE(path.stat().st_mode) == mode
        assert stat.S_IMODE((tmp_path / f"t{umask:o}.md").stat().st_mode) == mode


def test_killed_writers_temporaries_are_removed_by_the_next_write(tmp_path):
    """Case: five SIGKILLs with --checkpoint_every 1 left three .tmp files that were never cleaned."""
    from rnql_envs import atomic_write

    dead = subprocess.Popen(["true"])
    dead.wait()  # a pid that no longer runs
    target = tmp_path / "run.state.pt"
    litter = [tmp_path / f".run.state.pt.{dead.pid}.abc{i}.tmp" for i in range(3)]
    for p in litter:
        p.write_bytes(b"torn")
    live = tmp_path / f".run.state.pt.{os.getppid()}.live.tmp"  # a live writer's temporary is left alone
    live.write_bytes(b"in progress")
    other = tmp_path / f".other.pt.{dead.pid}.x.tmp"  # another file's temporary is not this write's business
    other.write_bytes(b"x")
    atomic_write(target, b"new")
    assert target.read_bytes() == b"new"
    assert not any(p.exists() for p in litter) and live.exists() and other.exists()


# --------------------------------------------------------------------------------- rnql-navigate
def test_navigate_keeps_its_figure_inside_out_whatever_the_world_is_named(tmp_path, capsys):
    """Case: a world file named ``../../escape`` made rnql-navigate write its figure outside --out."""
    import rnql_envs
    import yaml

    from torchrl_rnql.experiments.cli import navigate_main

    data = yaml.safe_load(pathlib.Path(rnql_envs.World.load("simple").source).read_text())
    data["name"] = "../../escape"
    world = tmp_path / "evil.yaml"
    world.write_text(yaml.safe_dump(data))
    out = tmp_path / "a" / "b" / "out"
    assert navigate_main(["--world", str(world), "--starts", "[nav_1]", "--max_steps", "5", "--out", str(out)]) == 0
    assert [p.name for p in out.iterdir()] == ["navigate__.._escape.png"]  # separators replaced
    assert [p for p in tmp_path.rglob("*.png")] == [out / "navigate__.._escape.png"]  # nothing outside --out


def test_navigate_into_an_unwritable_out_is_refused_before_the_runs(tmp_path, capsys):
    """Case: rnql-navigate ran every start, then a traceback when --out could not take the figure."""
    from torchrl_rnql.experiments.cli import navigate_main

    target = tmp_path / "a_file"
    target.write_text("x")
    with pytest.raises(SystemExit) as info:
        navigate_main(["--world", "simple", "--out", str(target)])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "is a file, not a folder" in err
