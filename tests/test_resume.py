"""Resumable training: a run stopped by SIGINT or killed by SIGKILL continues to the same final weights."""
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import torch

from torchrl_rnql.experiments.checkpoints import CheckpointError, load_module
from torchrl_rnql.experiments.config import ConfigError, make_config
from torchrl_rnql.experiments.run_state import load_run_state
from torchrl_rnql.experiments.training import TrainingInterrupted, state_path_for, train
from torchrl_rnql.exploration import BatchedBoltzmann

# No greedy check ever passes (check_every beyond the cap), so every run goes to the same step count.
RUN = dict(num_hidden=12, init_samples=30, max_train_steps=900, check_every=10_000, progress=False,
           tensorboard=False, checkpoint_every=200)


def _interrupt_at(monkeypatch, step):
    """Send SIGINT to this process when the exploration schedule reaches ``step``."""
    real = BatchedBoltzmann.step  # the training loop's exploration (train is train_batch with N = 1)

    def step_and_maybe_interrupt(self, frames=1, active=None):
        real(self, frames, active)
        if int(self.frames[0]) == step:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(BatchedBoltzmann, "step", step_and_maybe_interrupt)


@pytest.mark.parametrize("algo, covariance", [("rnql", "per_action"), ("rnql", "shared"), ("bpql", "per_action")])
def test_sigint_saves_and_resume_is_bit_identical(tmp_path, monkeypatch, algo, covariance):
    cfg = make_config(**RUN, algo=algo, covariance=covariance, seed=4)
    reference = train(cfg, tmp_path / "ref")
    _interrupt_at(monkeypatch, 517)
    with pytest.raises(TrainingInterrupted) as info:
        train(cfg, tmp_path / "run")
    assert info.value.steps == 517 and info.value.state_path == state_path_for(cfg, tmp_path / "run")
    state = load_run_state(info.value.state_path)
    assert state["counters"]["steps"] == 517 and len(state["actions"]) == 517
    monkeypatch.undo()
    resumed = train(cfg, tmp_path / "run", resume=info.value.state_path)
    assert resumed.train_steps == reference.train_steps == 900
    assert torch.equal(resumed.net.beta, reference.net.beta)
    for (name, a), b in zip(resumed.net.state_dict().items(), reference.net.state_dict().values()):
        assert torch.equal(a, b), name
    assert (resumed.collisions, resumed.episodes) == (reference.collisions, reference.episodes)
    assert not info.value.state_path.exists()  # removed once the run is over


def test_resume_refuses_other_options_and_bad_files(tmp_path, monkeypatch):
    cfg = make_config(**RUN, seed=1)
    _interrupt_at(monkeypatch, 250)
    with pytest.raises(TrainingInterrupted) as info:
        train(cfg, tmp_path)
    monkeypatch.undo()
    with pytest.raises(ConfigError, match="seed=1 \\(not 2\\)"):
        train(make_config(**RUN, seed=2), tmp_path, resume=info.value.state_path)
    empty = tmp_path / "empty.state.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"not a torchrl-rnql checkpoint \(.*empty.state.pt\)"):
        train(cfg, tmp_path, resume=empty)
    module = train(make_config(**{**RUN, "max_train_steps": 50}), tmp_path / "m").checkpoint
    with pytest.raises(CheckpointError, match="not a torchrl-rnql training state"):
        train(cfg, tmp_path, resume=module)


def _cli(*args, cwd):
    exe = pathlib.Path(sys.executable).parent / "rnql-train"
    return [str(exe), *args]


ARGS = ["--num_hidden", "12", "--init_samples", "30", "--max_train_steps", "1500", "--check_every", "100000",
        "--progress", "false", "--tensorboard", "false", "--checkpoint_every", "500", "--seed", "3"]


def _wait_for_state(path, proc, min_steps, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the run ended early: {proc.stderr.read()}")
        if path.exists():
            try:
                if load_run_state(path)["counters"]["steps"] >= min_steps:
                    return
            except CheckpointError:
                pass  # never happens with atomic writes, but do not let a race fail the test
        time.sleep(0.05)
    raise AssertionError("no state file in time")


@pytest.fixture(scope="module")
def command_reference(tmp_path_factory):
    """The folder of the uninterrupted command run of ARGS."""
    ref_dir = tmp_path_factory.mktemp("ref")
    subprocess.run(_cli(*ARGS, "--out", str(ref_dir), cwd=ref_dir), check=True, capture_output=True)
    return ref_dir


@pytest.mark.integration
@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL"])
def test_the_command_survives_sigint_and_sigkill(tmp_path, how, command_reference):
    ref_dir, run_dir = command_reference, tmp_path / "run"
    proc = subprocess.Popen(_cli(*ARGS, "--out", str(run_dir), cwd=tmp_path), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    state = run_dir / "avoidance_rnql_lsqi_seed3.state.pt"
    _wait_for_state(state, proc, 500)
    proc.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    if how == "SIGINT":
        assert proc.returncode == 130
        assert err.strip().count("\n") == 0 and "--resume" in err and "Traceback" not in err
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not (run_dir / "avoidance_rnql_lsqi_seed3.pt").exists()
    done = subprocess.run(_cli("--resume", str(state), cwd=tmp_path), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    a, meta_a = load_module(ref_dir / "avoidance_rnql_lsqi_seed3.pt")
    b, meta_b = load_module(run_dir / "avoidance_rnql_lsqi_seed3.pt")
    assert meta_a["train_steps"] == meta_b["train_steps"] == 1500
    assert torch.equal(a.beta, b.beta)
