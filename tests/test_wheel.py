"""The package as a pip user gets it: a non-editable wheel, run from a directory outside the repository."""
import json
import os
import pathlib
import site
import subprocess
import sys
import zipfile

import pytest

pytestmark = pytest.mark.integration

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory):
    """A fresh virtual environment holding only our wheel; its dependencies come from this one's
    site-packages through a .pth line (a directory listed there is searched, but its .pth files,
    such as the editable install's finder, are not run)."""
    root = tmp_path_factory.mktemp("wheel")
    build = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(root / "dist"), str(REPO)]
    # Without isolation when this environment can build (fast); else pip fetches the build backend.
    if subprocess.run([*build, "--no-build-isolation"], capture_output=True).returncode != 0:
        subprocess.run(build, check=True, capture_output=True)
    (wheel,) = (root / "dist").glob("torchrl_rnql-*.whl")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    venv_site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip()
    pathlib.Path(venv_site, "zz_dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, capture_output=True)
    workdir = root / "elsewhere"
    workdir.mkdir()
    return wheel, venv / "bin", workdir


def test_the_wheel_holds_the_shipped_modules_worlds_and_entry_points(wheel_env):
    wheel, _, _ = wheel_env
    names = zipfile.ZipFile(wheel).namelist()
    for task in ("avoidance", "goal_seeking"):
        for algo in ("rnql", "bpql"):
            assert f"torchrl_rnql/experiments/shipped/{task}_{algo}.pt" in names
    assert {f"rnql_envs/worlds/{w}.yaml" for w in ("simple", "complex", "maze", "open")} <= set(names)
    assert "torchrl_rnql/bench/world_sets.jsonl" in names  # rnql-bench worlds checks its sets against it
    # every module of the checkout is in the wheel (the package list in pyproject.toml is explicit)
    sources = {str(p.relative_to(REPO)) for p in (REPO / "torchrl_rnql").rglob("*.py")}
    sources |= {"rnql_envs/" + str(p.relative_to(REPO / "envs")) for p in (REPO / "envs").rglob("*.py")}
    assert sources <= set(names), sorted(sources - set(names))
    # the C avoidance step (rnql_envs._fast), built where a C compiler is (CI's machine has one)
    assert any(n.startswith("rnql_envs/_core.") and n.endswith((".so", ".pyd")) for n in names), names
    entry_points = zipfile.ZipFile(wheel).read(
        next(n for n in names if n.endswith("entry_points.txt"))).decode()
    for command in ("rnql-train", "rnql-navigate", "rnql-reproduce", "rnql-swap-dqn", "rnql-sweep", "rnql-bench"):
        assert command in entry_points


def test_main_job_and_training_run_from_the_wheel_outside_the_repo(wheel_env):
    _, bindir, workdir = wheel_env
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    where = subprocess.run([str(bindir / "python"), "-c", "import torchrl_rnql, rnql_envs; "
                            "print(torchrl_rnql.__file__); print(rnql_envs.__file__)"],
                           check=True, capture_output=True, text=True, cwd=workdir, env=env).stdout
    assert str(REPO) not in where  # the wheel's copy, not the checkout
    check = "from rnql_envs import _fast; assert _fast.available(), 'the C step is not available'"
    subprocess.run([str(bindir / "python"), "-c", check], check=True, capture_output=True, cwd=workdir, env=env)
    nav = subprocess.run([str(bindir / "rnql-navigate"), "--world", "maze", "--goal", "far"], capture_output=True,
                         text=True, cwd=workdir, env=env)
    assert nav.returncode == 0, nav.stderr
    assert "reached the goal from" in nav.stdout
    assert (workdir / "outputs" / "navigate" / "navigate_maze_far.png").is_file()
    train = subprocess.run([str(bindir / "rnql-train"), "--task", "avoidance", "--max_train_steps", "200",
                            "--init_samples", "60", "--check_every", "100", "--success_steps", "100",
                            "--progress", "false"], capture_output=True, text=True, cwd=workdir, env=env)
    assert train.returncode == 0, train.stderr
    assert (workdir / "outputs" / "train" / "avoidance_rnql_lsqi_seed0.pt").is_file()
    assert sorted(p.name for p in workdir.iterdir()) == ["outputs"]


def test_the_suite_runs_a_two_seed_cartpole_cell_from_the_wheel(wheel_env):
    """rnql-bench is package code: a wheel user runs a suite cell and gets its records and its page."""
    _, bindir, workdir = wheel_env
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run([str(bindir / "rnql-bench"), "run", "--tasks", "CartPole-v1", "--algos", "rnql-robust",
                          "--seeds", "0", "1", "--frames", "1000", "--eval_every", "500", "--records", "cell.jsonl",
                          "--page", "cell.md", "--progress", "false"], capture_output=True, text=True, cwd=workdir,
                         env=env)
    assert run.returncode == 0, run.stderr
    records = [json.loads(line) for line in (workdir / "cell.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in records) == [0, 1] and {r["task"] for r in records} == {"CartPole-v1"}
    assert "CartPole-v1" in (workdir / "cell.md").read_text()
    for name in ("cell.jsonl", "cell.md"):
        (workdir / name).unlink()
