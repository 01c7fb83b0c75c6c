"""The experiment scripts, each with a tiny budget, and the results writer."""
import math
import pathlib
import sys

import numpy as np
import pytest
import torch

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

import navigate  # noqa: E402
import reproduce  # noqa: E402
import train_avoidance  # noqa: E402
import train_goal_seeking  # noqa: E402
from train_behaviour import load_module, load_config_file, make_config, parse_config  # noqa: E402

TINY = ["--num-hidden", "10", "--init-samples", "20", "--max-train-steps", "300", "--check-every", "100",
        "--success-steps", "300", "--no-progress"]


def _tags(logdir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in pathlib.Path(logdir).rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events.parent))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


@pytest.mark.parametrize("algo", ["rnql", "bpql"])
def test_train_avoidance_tiny_run_saves_a_checkpoint_and_logs(tmp_path, algo):
    ckpt = tmp_path / "avoid.pt"
    result = train_avoidance.main([*TINY, "--algo", algo, "--seed", "3", "--logdir", str(tmp_path / "runs"),
                                   "--checkpoint", str(ckpt)])
    assert 100 <= result.train_steps <= 300
    net, meta = load_module(ckpt)
    assert meta["task"] == "avoidance" and meta["config"]["algo"] == algo
    assert torch.equal(net.beta, result.net.beta)
    tags = _tags(tmp_path / "runs")
    assert {"charts/SPS", "losses/td_loss", "charts/temperature", "charts/collisions"} <= tags
    if algo == "rnql":
        assert {"rnql/lsqi_lambda", "rnql/trace_P", "losses/q_values"} <= tags


def test_train_goal_seeking_tiny_run(tmp_path):
    result = train_goal_seeking.main([*TINY, "--seed", "1", "--logdir", "", "--checkpoint", str(tmp_path / "g.pt"),
                                      "--covariance", "per_action"])
    net, meta = load_module(tmp_path / "g.pt")
    assert meta["task"] == "goal_seeking" and net.in_features == 2 and net.num_actions == 5
    assert result.train_steps <= 300


def test_training_is_deterministic_for_a_seed(tmp_path):
    a = train_avoidance.main([*TINY, "--seed", "5", "--logdir", "", "--checkpoint", str(tmp_path / "a.pt")])
    b = train_avoidance.main([*TINY, "--seed", "5", "--logdir", "", "--checkpoint", str(tmp_path / "b.pt")])
    c = train_avoidance.main([*TINY, "--seed", "6", "--logdir", "", "--checkpoint", str(tmp_path / "c.pt")])
    assert torch.equal(a.net.beta, b.net.beta) and a.train_steps == b.train_steps
    assert not torch.equal(a.net.beta, c.net.beta)


def test_config_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match=r"unknown config keys \['num_hiden'\]"):
        make_config(num_hiden=10)
    with pytest.raises(ValueError, match="algo"):
        make_config(algo="sarsa")
    with pytest.raises(ValueError, match="gamma"):
        make_config(gamma=1.5)
    bad = tmp_path / "bad.yaml"
    bad.write_text("num_hidden: 10\nlearning_rate: 0.1\n")
    with pytest.raises(ValueError, match="learning_rate"):
        parse_config(["--config", str(bad)])
    good = tmp_path / "good.yaml"
    good.write_text("num_hidden: 12\nalgo: bpql\n")
    cfg = parse_config(["--config", str(good), "--num-hidden", "14"])
    assert cfg.algo == "bpql" and cfg.num_hidden == 14  # flags win over the file
    assert load_config_file(good) == {"num_hidden": 12, "algo": "bpql"}


def test_stall_detector_ends_spinning_but_not_moving():
    spin = train_avoidance.StallDetector(window=100, min_displacement=20.0)
    circle = [spin({"pose": np.array([3.8 * math.cos(t / 2), 3.8 * math.sin(t / 2), 0.0])}) for t in range(300)]
    assert not any(circle[:100]) and all(circle[100:])
    walk = train_avoidance.StallDetector(window=100, min_displacement=20.0)
    assert not any(walk({"pose": np.array([2.0 * t, 0.0, 0.0])}) for t in range(300))


def test_shipped_modules_navigate_simple_from_every_start():
    results = navigate.navigate("simple", None, navigate_starts := ["nav_1", "nav_2", "nav_3", "nav_4"],
                                avoidance=navigate.SHIPPED / "avoidance_rnql.pt",
                                goal_seeking=navigate.SHIPPED / "goal_seeking_rnql.pt")
    assert [r.start for r in results] == navigate_starts
    for r in results:
        assert r.success, f"{r.start}: did not reach the goal ({r.steps} steps)"
        assert not r.collision and r.min_clearance > 0


def test_navigate_main_writes_a_figure(tmp_path):
    fig = tmp_path / "nav.png"
    results = navigate.main(["--world", "simple", "--starts", "nav_1", "--figure", str(fig)])
    assert fig.stat().st_size > 10_000 and len(results) == 1


def test_navigate_rejects_swapped_checkpoints():
    with pytest.raises(ValueError, match="not an avoidance module"):
        navigate.navigate("simple", None, ["nav_1"], avoidance=navigate.SHIPPED / "goal_seeking_rnql.pt",
                          goal_seeking=navigate.SHIPPED / "goal_seeking_rnql.pt")


# -------------------------------------------------------------------------- results writer
def _fake_results():
    rng = np.random.default_rng(0)
    results = []
    for algo in reproduce.AVOIDANCE_ALGOS:
        for seed in range(3):
            conv = not (algo == "rnql" and seed == 2)
            tests = {f"{w}/{s}": dict(steps=int(rng.integers(10, 50_001)), collision=bool(rng.integers(0, 2)))
                     for w in reproduce.AVOIDANCE_TEST_WORLDS for s in reproduce.NAV_STARTS}
            results.append(dict(kind="avoidance", algo=algo, seed=seed, converged=conv, init_failed=False,
                                train_steps=250 * (seed + 1), train_time_s=1.0 + seed, checkpoint="x", tests=tests))
    for algo in reproduce.GOAL_ALGOS:
        for seed in range(3):
            tests = {s: dict(steps=100 + seed, reached=seed != 1) for s in ["train", *reproduce.GOAL_TEST_STARTS]}
            results.append(dict(kind="goal_seeking", algo=algo, seed=seed, converged=True, init_failed=False,
                                train_steps=500, train_time_s=2.0, checkpoint="x", tests=tests))
    nav = [dict(algo=a, seed=s, world=w, goal=g or "goal", start=st, reached=(s + len(st)) % 2 == 0,
                collision=False, steps=100)
           for a in reproduce.NAV_ALGOS for s in range(3) for w, g in reproduce.NAV_CASES for st in reproduce.NAV_STARTS]
    return results, nav


def test_results_writer_produces_well_formed_tables(tmp_path):
    results, nav = _fake_results()
    env = dict(python="3", torch="t", torchrl="r", tensordict="d", gymnasium="g", pymunk="p", numpy="n",
               cpu="cpu", cores=2, commit="abc")
    text = reproduce.write_results(tmp_path / "results.md", results, nav, reproduce.Protocol(trials=3),
                                   command="python scripts/reproduce.py", wall_s=60.0, env=env,
                                   figures=["a.png"], fig_rel="figures")
    assert (tmp_path / "results.md").read_text() == text
    tables, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    assert len(tables) >= 9
    for table in tables:
        widths = {row.count("|") for row in table}
        assert len(widths) == 1, table  # every row has the header's number of columns
        assert set(table[1].replace("|", "")) == {"-"}
    t2 = tables[0]
    assert "2/3" in t2[2]  # RNQL shared: seed 2 did not converge
    assert "375 ± 177" in t2[2]  # mean and STD of 250 and 500 over the converged trials
    assert "(0 could not initialise)" not in text
    assert "![a.png](figures/a.png)" in text
    assert text.count("**confirmed**") + text.count("**not confirmed**") >= 10


def test_reproduce_trial_runs_with_a_tiny_protocol(tmp_path):
    proto = reproduce.Protocol(trials=1, avoidance_steps=300, goal_steps=300, success_steps=200, goal_check_steps=100,
                               nav_steps=100, check_every=100, num_hidden=10)
    res = reproduce.run_trial("avoidance", "rnql-pa", 0, proto, str(tmp_path))
    assert set(res["tests"]) == {f"{w}/{s}" for w in reproduce.AVOIDANCE_TEST_WORLDS for s in reproduce.NAV_STARTS}
    assert all(1 <= t["steps"] <= 200 for t in res["tests"].values())
    assert pathlib.Path(res["checkpoint"]).is_file()


@pytest.mark.slow
def test_rnql_per_action_learns_avoidance_with_the_reproduction_settings(tmp_path):
    """With the full protocol (50,000-step stop rule), RNQL with per-action P converges for most seeds
    (8 of 8 seeds in the measurements behind docs/results.md's settings)."""
    proto = reproduce.Protocol()
    converged = 0
    for seed in range(3):
        res = reproduce.run_trial("avoidance", "rnql-pa", seed, proto, str(tmp_path))
        converged += res["converged"]
        if res["converged"]:
            assert all(t["steps"] >= 1 for t in res["tests"].values())
            assert res["tests"]["simple/nav_1"]["steps"] == proto.success_steps
    assert converged >= 2


def test_lean_navigation_matches_the_torchrl_rollout():
    avoid, _ = load_module(navigate.SHIPPED / "avoidance_rnql.pt")
    goal, _ = load_module(navigate.SHIPPED / "goal_seeking_rnql.pt")
    for world, goal_name, start in [("simple", None, "nav_2"), ("maze", "near", "nav_1")]:
        (torchrl_run,) = navigate.navigate(world, goal_name, [start], avoidance=navigate.SHIPPED / "avoidance_rnql.pt",
                                           goal_seeking=navigate.SHIPPED / "goal_seeking_rnql.pt", max_steps=600)
        lean, reached = navigate.navigate_lean(avoid, goal, world, goal_name, start, max_steps=600, record="pose")
        assert lean.steps == torchrl_run.steps and reached == torchrl_run.success
        np.testing.assert_allclose(lean.trajectory, torchrl_run.trajectory, atol=1e-4)


@pytest.mark.parametrize("algo", ["dqn", "rnql", "bpql"])
def test_swap_into_dqn_runs_for_every_algorithm(algo, tmp_path):
    import swap_into_dqn

    args = swap_into_dqn.Args(algo=algo, total_frames=300, learning_starts=100, batch_size=16, init_samples=50,
                              num_hidden=20, target_update=50, eval_episodes=1, log_dir=str(tmp_path), device="cpu")
    result = swap_into_dqn.main(args)
    assert result["algo"] == algo and result["frames"] == 300 and result["greedy_return"] >= 1
    assert "losses/td_loss" in _tags(tmp_path)
