"""Learners, rnql-swap-dqn, rnql-navigate and worlds under bad input (docs/reliability.md)."""
import pytest

from torchrl_rnql.experiments.cli import navigate_main, swap_main


def _fail(main, argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    return exc.value.code, err


@pytest.mark.parametrize("argv, message", [
    (["--gamma", "1.5"], "gamma: must be in [0, 1], got 1.5"),
    (["--gamma", "-1"], "gamma: must be in [0, 1], got -1.0"),
    (["--learning_starts", "-5"], "learning_starts: must be >= 0, got -5"),
    (["--target_update", "-1"], "target_update: must be >= 0, got -1"),
    (["--algo", "rnql", "--alpha", "-1"], "alpha: must be > 0, got -1.0"),
    (["--algo", "rnql", "--forgetting", "0"], "forgetting: must be in [0.001, 1], got 0.0"),
    (["--algo", "rnql", "--forgetting", "2"], "forgetting: must be in [0.001, 1], got 2.0"),
    (["--lr", "-1"], "lr: must be > 0, got -1.0"),
    (["--replay_size", "-1"], "replay_size: must be >= 0, got -1"),
    (["--total_frames", "50", "--frames_per_batch", "100"], "frames_per_batch: must be <= total_frames (50), got 100"),
    (["--algo", "rnql", "--preset", "robust", "--total_frames", "20"], "frames_per_batch: must be <= total_frames (20), got 50"),
    (["--seed", "-1"], "seed: a seed must be in [0, 2**32 - 1], got -1"),
    (["--seed", str(2**32)], "seed: a seed must be in [0, 2**32 - 1]"),
    (["--num_hidden", "0"], "num_hidden: must be >= 1, got 0"),
    (["--eval_episodes", "0"], "eval_episodes: must be >= 1, got 0"),
    (["--env", "Pendulum-v1"], "env: 'Pendulum-v1' has a Box action space"),
    (["--device", "foo"], "device: 'foo' is not a device of this machine"),
    (["--device", "cuda:99"], "device: 'cuda:99' is not a device of this machine"),
])
def test_swap_dqn_options_outside_their_domain_are_one_line_exit_2(argv, message, capsys, tmp_path):
    """rnql-swap-dqn: every numeric option, the seed, the env's action space and the device are checked
    before any work (before: gamma 1.5 / -1, learning_starts -5, target_update -1 ran and exited 0; the
    others gave tracebacks)."""
    out = tmp_path / "o"
    code, err = _fail(swap_main, [*argv, "--out", str(out)], capsys)
    assert code == 2 and message in err, err
    assert err.startswith("rnql-swap-dqn: error:") and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()  # refused before anything was written


def test_swap_dqn_and_train_read_one_domain_table():
    """The domains of rnql-swap-dqn's options shared with rnql-train are TrainConfig's entries (one table)."""
    from torchrl_rnql.experiments import config

    for name in ("num_hidden", "init_samples", "batch_size", "alpha", "forgetting", "lr"):
        assert config.SWAP_DOMAINS[name] is config.DOMAINS[name]
    with pytest.raises(config.ConfigError, match=r"forgetting: must be in \[0.001, 1\]"):
        config.make_config(forgetting=1e-4)
    with pytest.raises(config.ConfigError, match=r"forgetting: must be in \[0.001, 1\]"):
        config.make_swap_args(forgetting=1e-4)


@pytest.mark.parametrize("argv, message", [
    (["--safe_distance", "1e400"], "safe_distance: expected a finite float, got inf"),
    (["--safe_distance", "-1"], "safe_distance: must be > 0, got -1.0"),
    (["--safe_distance", "0"], "safe_distance: must be > 0, got 0.0"),
    (["--max_steps", "0"], "max_steps: must be >= 1, got 0"),
])
def test_navigate_numeric_options_outside_their_domain_are_one_line_exit_2(argv, message, capsys, tmp_path):
    """rnql-navigate: max_steps >= 1 and safe_distance finite and > 0, checked first (before:
    --safe_distance 1e400 reached the environment and died in a ValueError traceback)."""
    code, err = _fail(navigate_main, [*argv, "--world", "simple", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()
