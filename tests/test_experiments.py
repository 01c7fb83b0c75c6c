"""The experiments as library code: config validation, training, checkpoints, navigation, the swap showcase."""
import math
import pathlib

import numpy as np
import pytest
import torch

from torchrl_rnql.experiments.behaviours import StallDetector
from torchrl_rnql.experiments.checkpoints import (
    CheckpointError,
    load_module,
    save_module,
    shipped_checkpoint,
)
from torchrl_rnql.experiments.config import ConfigError, make_config
from torchrl_rnql.experiments.navigation import navigate, navigate_lean
from torchrl_rnql.experiments.training import train

TINY = dict(num_hidden=10, init_samples=20, max_train_steps=300, check_every=100, success_steps=300, progress=False)


def _tags(logdir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in pathlib.Path(logdir).rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events.parent))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


# ------------------------------------------------------------------------------------------ config
@pytest.mark.parametrize("key, value, message", [
    ("num_hidden", "thirty", "num_hidden: expected an int, got 'thirty'"),
    ("max_train_steps", math.inf, "max_train_steps: expected an int"),
    ("seed", 1.5, "seed: expected an int, got 1.5"),
    ("progress", "no", "progress: expected a bool"),
    ("alpha", True, "alpha: expected a float, got True"),
    ("alpha", math.nan, "alpha: expected a finite float"),
    ("algo", "sarsa", r"algo: expected one of \['rnql', 'bpql', 'dqn'\]"),
    ("task", "flying", "task: expected one of"),
    ("gamma", 1.5, r"gamma: must be in \(0, 1\)"),
    ("num_hidden", 0, "num_hidden: must be >= 1"),
    ("num_hiden", 10, r"unknown option\(s\) \['num_hiden'\]"),
])
def test_config_errors_name_the_key_and_the_expected_type(key, value, message):
    with pytest.raises(ConfigError, match=message):
        make_config(**{key: value})


def test_config_accepts_an_int_for_a_float_and_names_runs_by_what_applies():
    cfg = make_config(alpha=2, algo="bpql", seed=4)
    assert cfg.alpha == 2.0 and isinstance(cfg.alpha, float)
    assert cfg.run_name == "avoidance_bpql_seed4"  # a BPQL run carries no RNQL start in its name
    assert make_config(init="original", init_samples=60, num_hidden=50).run_name == "avoidance_rnql_original_seed0"
    assert make_config(init="original", init_samples=25, num_hidden=50).init_samples == 25  # N0 < L: pinv start


def test_stall_detector_ends_spinning_but_not_moving():
    spin = StallDetector(window=100, min_displacement=20.0)
    circle = [spin({"pose": np.array([3.8 * math.cos(t / 2), 3.8 * math.sin(t / 2), 0.0])}) for t in range(300)]
    assert not any(circle[:100]) and all(circle[100:])
    walk = StallDetector(window=100, min_displacement=20.0)
    assert not any(walk({"pose": np.array([2.0 * t, 0.0, 0.0])}) for t in range(300))


# ---------------------------------------------------------------------------------------- training
@pytest.mark.parametrize("algo", ["rnql", "bpql"])
def test_train_avoidance_tiny_run_saves_a_checkpoint_and_logs_under_out(tmp_path, algo):
    result = train(make_config(**TINY, algo=algo, seed=3), tmp_path)
    assert 100 <= result.train_steps <= 300
    ckpt = pathlib.Path(result.checkpoint)
    assert ckpt.parent == tmp_path and ckpt.name == make_config(algo=algo, seed=3).run_name + ".pt"
    net, meta = load_module(ckpt, task="avoidance")
    assert meta["config"]["algo"] == algo and meta["algo"] == algo
    assert torch.equal(net.beta, result.net.beta)
    tags = _tags(tmp_path / "tensorboard")
    assert {"charts/SPS", "losses/td_loss", "charts/temperature", "charts/collisions"} <= tags
    if algo == "rnql":
        assert {"rnql/lsqi_lambda", "rnql/trace_P", "losses/q_values"} <= tags
    assert {p.name for p in tmp_path.iterdir()} == {ckpt.name, "tensorboard"}


def test_train_goal_seeking_tiny_run(tmp_path):
    result = train(make_config(**TINY, task="goal_seeking", seed=1, tensorboard=False), tmp_path)
    net, meta = load_module(result.checkpoint, task="goal_seeking")
    assert net.in_features == 2 and net.num_actions == 5 and result.train_steps <= 300
    assert not (tmp_path / "tensorboard").exists()


def test_training_is_deterministic_for_a_seed(tmp_path):
    a = train(make_config(**TINY, seed=5, tensorboard=False), tmp_path / "a")
    b = train(make_config(**TINY, seed=5, tensorboard=False), tmp_path / "b")
    c = train(make_config(**TINY, seed=6, tensorboard=False), tmp_path / "c")
    assert torch.equal(a.net.beta, b.net.beta) and a.train_steps == b.train_steps
    assert not torch.equal(a.net.beta, c.net.beta)


def test_training_uses_the_papers_setting_without_a_target_copy(tmp_path, monkeypatch):
    """The paper's setting: RNQL bootstraps from the online network (no target copy), one row a step."""
    import torchrl_rnql.experiments.batched_training as batched_training
    from torchrl_rnql.batched import BatchedRNQLUpdater

    seen = {}
    real = batched_training.make_batched_learner

    def spy(*args, **kwargs):
        seen["learner"] = real(*args, **kwargs)
        return seen["learner"]

    monkeypatch.setattr(batched_training, "make_batched_learner", spy)
    result = train(make_config(**{**TINY, "max_train_steps": 30}, tensorboard=False), tmp_path)
    updater = seen["learner"].updater
    assert isinstance(updater, BatchedRNQLUpdater) and result.train_steps == 30
    assert [k for k in updater.state_dict() if "target" in k] == ["init_targets"]  # the LSQI start's T0 only
    assert int(updater.rls.num_updates[0]) == 30 - updater.init_samples  # one recursive update a step


# ------------------------------------------------------------------------------------- checkpoints
def test_shipped_checkpoints_are_package_data_and_load():
    for task in ("avoidance", "goal_seeking"):
        for algo in ("rnql", "bpql"):
            path = shipped_checkpoint(task, algo)
            assert path.is_file(), path
            net, meta = load_module(path, task=task)
            assert meta["task"] == task
    with pytest.raises(CheckpointError, match="flying"):
        shipped_checkpoint("flying")


def test_bad_checkpoints_are_refused_by_name(tmp_path):
    good = shipped_checkpoint("avoidance")
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_module(tmp_path / "missing.pt")
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"not a torchrl-rnql checkpoint \(.*empty.pt\): "):
        load_module(empty)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(CheckpointError, match=r"not a torchrl-rnql checkpoint \(.*truncated.pt\): "):
        load_module(truncated)
    corrupted = tmp_path / "corrupted.pt"
    data = bytearray(good.read_bytes())
    data[:64] = b"\x00" * 64  # the archive's header
    corrupted.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"not a torchrl-rnql checkpoint \(.*corrupted.pt\)"):
        load_module(corrupted)
    ckpt = torch.load(good, weights_only=True)
    ckpt["state_dict"]["beta"][0, 0] += 0.5  # finite, silently wrong weights
    flipped = tmp_path / "flipped.pt"
    torch.save(ckpt, flipped)
    with pytest.raises(CheckpointError, match="do not match their recorded SHA-256"):
        load_module(flipped)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="missing 'task'"):
        load_module(other)
    with pytest.raises(CheckpointError, match="not a 'goal_seeking' module"):
        load_module(good, task="goal_seeking")
    net, meta = load_module(good)
    with torch.no_grad():
        net.beta[0, 0] = float("nan")
    nan_path = save_module(tmp_path / "nan.pt", net, task="avoidance", algo="rnql", config={})
    with pytest.raises(CheckpointError, match="beta contains NaN or inf"):
        load_module(nan_path)
    assert "sha256" in torch.load(nan_path, weights_only=True)
    with pytest.raises(CheckpointError, match="task must be one of"):
        save_module(tmp_path / "x.pt", net, task="flying", algo="rnql", config={})
    assert not (tmp_path / "x.pt").exists()
    # metadata is checked on load: a BPQL file relabelled as RNQL, a future format, a task of the wrong size
    bpql_path = shipped_checkpoint("avoidance", "bpql")
    ckpt = torch.load(bpql_path, weights_only=True)
    for change, message in ((dict(algo="rnql"), "trainable_hidden"), (dict(format_version=99), "format version 99"),
                            (dict(kind="something else"), "kind is 'something else'"),
                            (dict(task="goal_seeking"), "reads 2 inputs"), (dict(observation_size=9), "observation_size 9")):
        bad = tmp_path / "meta.pt"
        torch.save({**ckpt, **change}, bad)
        with pytest.raises(CheckpointError, match=message):
            load_module(bad)


def test_checkpoints_carry_their_metadata(tmp_path):
    net, meta = load_module(shipped_checkpoint("goal_seeking", "rnql"))
    from torchrl_rnql import __version__
    assert meta["kind"] == "torchrl-rnql behaviour module" and meta["format_version"] == 1
    assert meta["package_version"] == __version__ and meta["algo"] == "rnql"
    assert meta["observation_size"] == 2 and meta["num_actions"] == 5


def test_save_is_atomic_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    net, _ = load_module(shipped_checkpoint("avoidance"))
    path = save_module(tmp_path / "m.pt", net, task="avoidance", algo="rnql", config={})
    before = path.read_bytes()

    def broken_save(obj, f):
        f.write(b"partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(RuntimeError, match="disk full"):
        save_module(path, net, task="avoidance", algo="rnql", config={})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]  # no temporary file left behind


# -------------------------------------------------------------------------------------- navigation
def test_shipped_modules_navigate_simple_from_every_start():
    starts = ["nav_1", "nav_2", "nav_3", "nav_4"]
    results = navigate("simple", None, starts)  # the shipped RNQL modules by default
    assert [r.start for r in results] == starts
    for r in results:
        assert r.success, f"{r.start}: did not reach the goal ({r.steps} steps)"
        assert not r.collision and r.min_clearance > 0


def test_navigate_rejects_swapped_checkpoints():
    with pytest.raises(CheckpointError, match="not a 'avoidance' module"):
        navigate("simple", None, ["nav_1"], avoidance=shipped_checkpoint("goal_seeking"))


def test_lean_navigation_matches_the_torchrl_rollout():
    avoid, _ = load_module(shipped_checkpoint("avoidance"))
    goal, _ = load_module(shipped_checkpoint("goal_seeking"))
    for world, goal_name, start in [("simple", None, "nav_2"), ("maze", "near", "nav_1")]:
        (torchrl_run,) = navigate(world, goal_name, [start], max_steps=600)
        lean, reached = navigate_lean(avoid, goal, world, goal_name, start, max_steps=600, record="pose")
        assert lean.steps == torchrl_run.steps and reached == torchrl_run.success
        np.testing.assert_allclose(lean.trajectory, torchrl_run.trajectory, atol=1e-4)


# ------------------------------------------------------------------------------------ swap showcase
@pytest.mark.parametrize("algo", ["dqn", "rnql", "bpql"])
def test_swap_into_dqn_runs_for_every_algorithm(algo, tmp_path):
    from torchrl_rnql.experiments.swap import SwapArgs, run

    args = SwapArgs(algo=algo, total_frames=300, learning_starts=100, batch_size=16, init_samples=50,
                    num_hidden=20, target_update=50, eval_episodes=1, out=str(tmp_path), device="cpu")
    result = run(args)
    assert result["algo"] == algo and result["frames"] == 300 and result["greedy_return"] >= 1
    assert "losses/td_loss" in _tags(tmp_path / "tensorboard")
    assert (tmp_path / "result.json").is_file()
