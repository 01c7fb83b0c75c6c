"""The entry points: --help, type-checked options and config files, one-line user errors, outputs under --out."""
import os
import subprocess
import sys
import textwrap

import pytest

from torchrl_rnql.experiments.checkpoints import load_module, shipped_checkpoint
from torchrl_rnql.experiments.cli import navigate_main, reproduce_main, swap_main, train_main

TINY = ["--num_hidden", "10", "--init_samples", "20", "--max_train_steps", "200", "--check_every", "100",
        "--success_steps", "100", "--progress", "false", "--tensorboard", "false"]


def _run(main, argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


@pytest.mark.parametrize("main, option", [(train_main, "--num_hidden"), (navigate_main, "--safe_distance"),
                                          (reproduce_main, "--from_trials"), (swap_main, "--replay_size")])
def test_help_lists_every_option_with_type_default_and_description(main, option, capsys):
    code, out, _ = _run(main, ["--help"], capsys)
    assert code == 0 and option in out and "--out" in out
    if main is train_main:
        for text in ("L, the number of hidden nodes (type: int, default: 50)", "{avoidance,goal_seeking}",
                     "{rnql,bpql,dqn}", "default: per_action"):
            assert text in " ".join(out.split()), text


def test_help_imports_neither_torch_nor_torchrl():
    code = textwrap.dedent("""
        import sys
        from torchrl_rnql.experiments.cli import train_main
        try:
            train_main(["--help"])
        except SystemExit:
            pass
        heavy = sorted(m for m in ("torch", "torchrl", "tensordict", "pymunk", "gymnasium") if m in sys.modules)
        print("HEAVY", heavy)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "HEAVY []" in out


@pytest.mark.parametrize("yaml_text, message", [
    ("num_hidden: thirty\n", 'key "num_hidden": Expected a <class \'int\'>. Got value: thirty'),
    ("max_train_steps: .inf\n", 'key "max_train_steps": Expected a <class \'int\'>'),
    ("seed: 1.5\n", 'key "seed": Expected a <class \'int\'>'),
    ("progress: 'no'\n", 'key "progress": expected a bool'),
    ("alpha: true\n", 'key "alpha": Expected a <class \'float\'>'),
    ("seed: 1\nseed: 2\n", "duplicate key 'seed'"),
    ("num_hiden: 10\n", "num_hiden"),
    ("algo: sarsa\n", 'key "algo"'),
])
def test_config_file_values_are_checked_by_type(tmp_path, yaml_text, message, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml_text)
    code, _, err = _run(train_main, ["--config", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and message in err
    assert err.count("\n") == 1 and err.startswith("rnql-train: error:")
    assert not (tmp_path / "o").exists()  # a rejected command writes nothing


@pytest.mark.parametrize("main, argv, message", [
    (train_main, ["--algo", "foo"], 'key "algo"'),
    (train_main, ["--gamma", "1.5"], "gamma: must be in (0, 1)"),
    (train_main, ["--world", "mazee"], "unknown world 'mazee'"),
    (navigate_main, ["--world", "mazee"], "unknown world 'mazee'"),
    (navigate_main, ["--world", "maze", "--goal", "farr"], "no goal 'farr'"),
    (navigate_main, ["--starts", "[nav_9]"], "unknown starts ['nav_9']"),
    (navigate_main, ["--avoidance", "/no/such.pt"], "no checkpoint at /no/such.pt"),
    (reproduce_main, ["--trials", "0"], "--trials: must be >= 1"),
    (swap_main, ["--env", "NoSuchEnv-v0"], "unknown gymnasium id"),
    (swap_main, ["--algo", "sarsa"], 'key "algo"'),
])
def test_user_errors_are_one_line_and_exit_2(main, argv, message, capsys, tmp_path):
    code, _, err = _run(main, [*argv, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_a_wrong_checkpoint_is_one_line(tmp_path, capsys):
    code, _, err = _run(navigate_main, ["--world", "simple", "--starts", "[nav_1]", "--out", str(tmp_path),
                                        "--avoidance", str(shipped_checkpoint("goal_seeking"))], capsys)
    assert code == 2 and "not a 'avoidance' module" in err and err.count("\n") == 1


def test_train_writes_under_out_and_says_so(tmp_path, capsys):
    assert train_main([*TINY, "--task", "goal_seeking", "--algo", "bpql", "--seed", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    path = tmp_path / "goal_seeking_bpql_seed2.pt"  # BPQL: no RNQL start in the name
    assert f"wrote {path}" in out
    net, meta = load_module(path, task="goal_seeking")
    assert meta["config"]["algo"] == "bpql" and meta["config"]["seed"] == 2


def test_config_file_and_flags_combine_flags_win(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("num_hidden: 12\nalgo: bpql\nseed: 7\n")
    assert train_main(["--config", str(cfg), *TINY, "--out", str(tmp_path)]) == 0
    _, meta = load_module(tmp_path / "avoidance_bpql_seed7.pt")
    assert meta["config"]["num_hidden"] == 10 and meta["config"]["algo"] == "bpql"


def test_navigate_main_job_writes_a_figure(tmp_path, capsys):
    assert navigate_main(["--world", "simple", "--starts", "[nav_1]", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    figure = tmp_path / "navigate_simple.png"
    assert figure.stat().st_size > 10_000 and f"wrote {figure}" in out
    assert "| simple | default | nav_1 | reached |" in out


@pytest.mark.integration
def test_entry_points_are_installed_and_exit_2_on_user_error(tmp_path):
    bindir = os.path.dirname(sys.executable)
    for name in ("rnql-train", "rnql-navigate", "rnql-reproduce", "rnql-swap-dqn", "rnql-sweep", "rnql-bench"):
        exe = os.path.join(bindir, name)
        assert os.path.isfile(exe), f"{name} is not installed; pip install -e . again"
    proc = subprocess.run([os.path.join(bindir, "rnql-navigate"), "--world", "nowhere"], capture_output=True,
                          text=True, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and proc.stdout == ""
    assert list(tmp_path.iterdir()) == []
