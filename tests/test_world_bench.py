"""The generated benchmark of unknown worlds: the planner, the world sets and their manifest, the runs
and their metrics, and a smoke run of ``rnql-bench worlds`` (docs/unknown_worlds.md)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from torchrl_rnql.bench.records import BenchError

import rnql_envs
from rnql_envs.obstacles import Circle, Segment
from rnql_envs.planner import DEFAULT_INFLATION, clearance_grid, shortest_path
from torchrl_rnql.bench import worlds as W


def _world(obstacles=(), **kw):
    return rnql_envs.World(name="t", width=200.0, height=200.0, obstacles=tuple(obstacles),
                           starts={"a": (20.0, 100.0, 0.0)}, goals={"g": (180.0, 100.0)}, default_goal="g", **kw)


def test_clearance_grid_matches_the_physics_space_at_random_points():
    world = W.generate("dense", 0).world
    grid = clearance_grid(world)
    space = world.build_space()
    rng = np.random.default_rng(0)
    for x, y in rng.uniform([0, 0], [world.width, world.height], size=(200, 2)):
        # the grid holds cell centres: within half a cell's diagonal of the exact clearance (pymunk's)
        want = world.clearance(float(x), float(y), space)
        if want > 0:  # pymunk reports 0-ish inside shapes; the grid is negative there
            assert abs(grid.at(x, y) - want) <= grid.resolution * math.sqrt(0.5) + 1e-9


def test_shortest_path_in_an_open_arena_is_the_straight_line():
    path = shortest_path(_world(), (20.0, 100.0), (180.0, 100.0))
    assert path is not None and len(path.points) == 2
    assert path.length == pytest.approx(160.0, abs=1e-9)
    assert path.grid_length >= path.length - 1.0


def test_shortest_path_goes_round_a_disc_and_a_wall_cuts_it():
    disc = _world([Circle((100.0, 100.0), 30.0)])
    path = shortest_path(disc, (20.0, 100.0), (180.0, 100.0))
    # around a disc of radius 30 + the inflation: at least the tangent-arc-tangent length, and a
    # near-taut grid path is within a few percent of it
    r = 30.0 + DEFAULT_INFLATION
    d = 80.0
    tangent = math.sqrt(d * d - r * r)
    geodesic = 2 * tangent + r * (math.pi - 2 * math.acos(r / d))
    assert geodesic - 1.0 <= path.length <= geodesic * 1.03
    for p, q in zip(path.points, path.points[1:]):  # every taut segment keeps off the disc
        t = np.linspace(0, 1, 200)[:, None]
        pts = p + t * (q - p)
        assert (np.hypot(pts[:, 0] - 100.0, pts[:, 1] - 100.0) >= 30.0 + DEFAULT_INFLATION - 1.5).all()
    wall = _world([Segment((100.0, 0.0), (100.0, 200.0), 1.5)])
    assert shortest_path(wall, (20.0, 100.0), (180.0, 100.0)) is None
    assert shortest_path(_world(), (1.0, 1.0), (180.0, 100.0)) is None  # a start inside the inflation
    with pytest.raises(ValueError, match="start"):
        shortest_path(_world(), (math.nan, 1.0), (180.0, 100.0))


def test_a_world_is_determined_by_its_level_and_seed_and_its_pairs_are_proven():
    a, b = W.generate("sparse", 3), W.generate("sparse", 3)
    assert a.sha256() == b.sha256() and a.pairs == b.pairs
    assert W.generate("sparse", 4).sha256() != a.sha256()
    for bw in (a, W.generate("maze", 2), W.generate("dense", 5)):
        grid = clearance_grid(bw.world)
        for pair in bw.pairs:
            start = bw.world.start(pair.start)[:2]
            assert math.dist(start, bw.world.goal(None)) >= W.MIN_PAIR_DISTANCE
            path = shortest_path(bw.world, start, bw.world.goal(None), grid=grid)
            assert path is not None and path.length == pytest.approx(pair.shortest)
    with pytest.raises(ValueError, match="unknown level"):
        W.generate("cave", 0)
    with pytest.raises(ValueError, match="seed"):
        W.level_params("maze", -1)


def test_the_sets_are_disjoint_and_the_manifest_lists_300_reported_worlds():
    manifest = W.read_manifest()
    assert {k: len(v) for k, v in manifest.items()} == {"tuning": 90, "reported": 300}
    names = {s: {line["name"] for line in v} for s, v in manifest.items()}
    assert not names["tuning"] & names["reported"]
    assert all(line["seed"] >= 1000 for line in manifest["reported"])
    assert all(line["pairs"] for v in manifest.values() for line in v)


def test_a_regenerated_set_matches_the_manifest_and_a_changed_manifest_is_named(tmp_path):
    digest, worlds = W.check_set("reported", limit=2)
    assert len(digest) == 64 and [bw.name for bw in worlds][:2] == ["sparse-1000", "sparse-1001"]
    lines = open(W.MANIFEST, encoding="utf-8").read().splitlines()
    first = json.loads(lines[0])
    first["pairs"][0]["shortest"] += 1.0
    bad = tmp_path / "manifest.jsonl"
    bad.write_text("\n".join([json.dumps(first)] + lines[1:]) + "\n")
    with pytest.raises(ValueError, match=first["name"]):
        W.check_set(first["set"], levels=(first["level"],), limit=1, manifest=bad)


def test_spl_and_endings_of_runs_on_a_straight_pair():
    import gymnasium as gym

    from torchrl_rnql.bench.world_runs import run_pair

    world = _world()
    bw = W.BenchWorld("sparse", 0, world, (W.Pair("a", "g", 160.0),), {})
    env = gym.make("RNQL/Navigation-v0", world=world, start="a", goal="g").unwrapped
    ahead = 2  # the zero heading change: straight at the goal
    rec, traj = run_pair(env, bw, bw.pairs[0], lambda env: (lambda obs: ahead))
    assert rec["ending"] == "reached"
    # the robot drives 155 units straight to the goal's disc: SPL = 155 / path length = 1 to rounding
    assert rec["spl"] == pytest.approx(1.0, abs=0.02) and rec["spl"] <= 1.0
    assert traj[0] == [20.0, 100.0] and len(traj) >= rec["steps"] // 5
    rec, _ = run_pair(env, bw, bw.pairs[0], lambda env: (lambda obs: 0), max_steps=300)  # spins on the spot
    assert rec["ending"] in ("stall", "collision") and rec["spl"] == 0.0
    rec, _ = run_pair(env, bw, bw.pairs[0], lambda env: (lambda obs: ahead), max_steps=10)
    assert rec["ending"] == "timeout" and rec["steps"] == 10


def _bench(*args, cwd):
    launcher = "import sys; from torchrl_rnql.bench.cli import bench_main; sys.exit(bench_main())"
    return subprocess.run([sys.executable, "-c", launcher, *args], capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.mark.integration
def test_the_world_benchmark_smoke_run_resumes_and_writes_its_page(tmp_path):
    records, page = tmp_path / "r.jsonl", tmp_path / "page.md"
    args = ["worlds", "--records", str(records), "--set", "reported", "--limit", "1", "--controllers", "rnql-shipped",
            "--progress", "false"]
    proc = _bench(*args, "--page", str(page), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    runs = [json.loads(x) for x in records.read_text().splitlines() if json.loads(x)["kind"] == "run"]
    pairs = sum(len(line["pairs"]) for line in W.read_manifest()["reported"] if line["name"].endswith("-1000"))
    assert len(runs) == pairs and {r["level"] for r in runs} == set(W.LEVELS)
    assert all(r["ending"] in ("reached", "collision", "stall", "timeout") and 0.0 <= r["spl"] <= 1.0 for r in runs)
    before = records.read_text()
    assert _bench(*args, cwd=tmp_path).returncode == 0
    assert records.read_text() == before  # nothing left to run
    text = page.read_text()
    assert "| rnql-shipped | all |" in text and (tmp_path / "figures" / "unknown_worlds" / "gallery_maze.png").is_file()
    bad = _bench("worlds", "--records", str(records), "--set", "secret", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "--set" in bad.stderr


def test_trajectory_members_append_and_a_torn_last_member_is_skipped_with_a_warning(tmp_path):
    from torchrl_rnql.bench.world_bench import append_trajectories, read_trajectories

    path = tmp_path / "t.jsonl.gz"
    first = [dict(world="a", xy=[[1.0, 2.0]]), dict(world="a", xy=[])]
    append_trajectories(path, first)
    size = path.stat().st_size
    append_trajectories(path, [dict(world="b", xy=[[3.0, 4.0]] * 50)])
    assert read_trajectories(path) == first + [dict(world="b", xy=[[3.0, 4.0]] * 50)]
    with open(path, "r+b") as fh:  # a writer killed in the middle of its member
        fh.truncate(size + 10)
    with pytest.warns(RuntimeWarning, match="torn or corrupt"):
        assert read_trajectories(path) == first
    assert read_trajectories(tmp_path / "none.gz") == []


def test_the_committed_results_page_shows_the_table_of_the_committed_records():
    import pathlib

    from torchrl_rnql.bench.world_report import table
    from torchrl_rnql.experiments.jsonlines import read_records

    root = pathlib.Path(__file__).resolve().parents[1]
    records = read_records(root / "benchmarks" / "results" / "worlds" / "reported.jsonl")
    page = (root / "docs" / "unknown_worlds_results.md").read_text()
    assert table(records) in page, ("docs/unknown_worlds_results.md is stale: rnql-bench worlds --records "
                                    "benchmarks/results/worlds/reported.jsonl --page docs/unknown_worlds_results.md")
    from torchrl_rnql.bench.world_bench import current_runs

    runs = current_runs(records)
    # every unit ran every pair of the reported set once (a unit run again counts its latest runs)
    pairs = sum(len(line["pairs"]) for line in W.read_manifest()["reported"])
    units = {(r["algo"], r["seed"]) for r in runs}
    assert len(runs) == pairs * len(units) and len({(r["algo"], r["seed"], r["world"], r["start"]) for r in runs}) == len(runs)


def test_the_switch_tuning_scores_every_safe_distance_on_the_tuning_pairs_and_its_choice_is_the_records(tmp_path):
    from torchrl_rnql.bench import switch_tuning as st
    from torchrl_rnql.experiments.checkpoints import shipped_checkpoint

    paths = [shipped_checkpoint("avoidance"), shipped_checkpoint("goal_seeking")]
    units = lambda algo, seeds: [dict(seed=s, paths=paths if s == 1000 else None) for s in seeds]  # noqa: E731
    records = st.tune_switch(units, ["rnql"], seeds=(1000, 1001), grid=(10.0, 15.0), limit=1)
    assert [(r["controller"], r["params"]["safe_distance"]) for r in records] == [("rnql", 10.0), ("rnql", 15.0)]
    pairs = sum(len(bw.pairs) for bw in W.world_set("tuning", limit=1))
    for r in records:
        assert r["runs"] == 2 * pairs and [p["seed"] for p in r["seeds"]] == [1000, 1001]
        assert r["seeds"][1]["outcomes"] == "n" * pairs and r["seeds"][1]["success"] == 0  # no module: all fail
        assert r["success"] == r["seeds"][0]["success"] == r["seeds"][0]["outcomes"].count("r")
    path = tmp_path / "switch.jsonl"
    st.write(path, records, dict(worlds=["w"], seeds=[1000, 1001]))
    best = max(records, key=lambda r: (r["success"], -(r["mean_steps"] or 1e9), -r["params"]["safe_distance"]))
    assert st.chosen(path) == {"rnql": best["params"]["safe_distance"]}
    # a later tuning run of another algorithm keeps this one's lines; one of the same algorithm replaces them
    other = [dict(r, controller="bpql") for r in records]
    st.write(path, other, dict(worlds=["w"], seeds=[1000, 1001]))
    assert st.chosen(path) == {"rnql": best["params"]["safe_distance"], "bpql": best["params"]["safe_distance"]}
    st.write(path, [dict(records[0], success=10**6)], dict(worlds=["w"], seeds=[1000, 1001]))
    assert st.chosen(path) == {"rnql": 10.0, "bpql": best["params"]["safe_distance"]}
    with pytest.raises(BenchError, match="other worlds"):
        st.write(path, other, dict(worlds=["v"], seeds=[1000, 1001]))


def test_tune_switch_refuses_reported_seeds():
    from torchrl_rnql.bench.records import BenchError
    from torchrl_rnql.bench.world_bench import WorldBenchOptions, tune_switch

    with pytest.raises(BenchError, match="reported seeds"):
        tune_switch(WorldBenchOptions(records="x.jsonl", suite_records="s.jsonl", algos=("rnql",), seeds=(1000, 2003)))


def test_a_unit_whose_modules_changed_is_run_again_and_its_new_runs_count(tmp_path, monkeypatch):
    from torchrl_rnql.bench import world_bench as WB
    from torchrl_rnql.bench.world_runs import learned_controller
    from torchrl_rnql.experiments.checkpoints import shipped_checkpoint
    from torchrl_rnql.experiments.jsonlines import read_records
    from torchrl_rnql.experiments.navigation import load_behaviours

    paths = [shipped_checkpoint("avoidance"), shipped_checkpoint("goal_seeking")]
    config = dict(modules=["a.pt", "g.pt"], solved=[True, True], train_frames=750, train_wall_s=1.0)

    def units(cfg):
        return lambda o: [dict(algo="rnql", seed=2000, config=cfg,
                               make=lambda: learned_controller(*load_behaviours(*paths)))]

    def outcomes(runs):
        return [{k: v for k, v in r.items() if k != "eval_wall_s"} for r in runs]

    o = WB.WorldBenchOptions(records=str(tmp_path / "r.jsonl"), levels=("sparse",), limit=1, progress=False)
    monkeypatch.setattr(WB, "controller_units", units(config))
    first = WB.run_world_bench(o)
    assert first and len(read_records(o.records)) == 1 + len(first)
    monkeypatch.setattr(WB, "controller_units", units(dict(config, train_wall_s=2.0)))  # a timing: nothing to run
    assert WB.run_world_bench(o) == first and len(read_records(o.records)) == 1 + len(first)
    monkeypatch.setattr(WB, "controller_units", units(dict(config, train_frames=1000)))  # retrained to another end
    again = WB.run_world_bench(o)
    held = read_records(o.records)
    assert len(held) == 2 * (1 + len(first)) and held[1 + len(first)]["replaces"] is True
    assert outcomes(again) == outcomes(first) and again == held[2 + len(first):]  # the new runs, the same modules
    assert WB.run_world_bench(o) == again  # run again once only
