"""The reproduction (``rnql-reproduce``): the protocol's trials, and the whole run end to end (tests/test_results_page.py: the page)."""
import dataclasses
import json
import pathlib

import pytest

from torchrl_rnql.experiments import protocol as P
from torchrl_rnql.experiments.checkpoints import load_module
from torchrl_rnql.experiments.greedy_tests import TRACK_EVERY
from torchrl_rnql.experiments.report import tables
from torchrl_rnql.experiments.reproduction import reproduce

REPO = pathlib.Path(__file__).resolve().parents[1]
TINY = P.Protocol(trials=1, avoidance_steps=300, goal_steps=300, success_steps=200, goal_check_steps=100,
                  nav_steps=100, check_every=100, num_hidden=10, tuned=False)


def _row(table: str, label: str) -> list[str]:
    (line,) = [ln for ln in table.splitlines() if ln.startswith(f"| {label} |")]
    return [c.strip() for c in line.strip("|").split("|")]


# ------------------------------------------------------------------------------------------ trials
def test_a_trial_trains_tests_and_records_its_module(tmp_path):
    res = P.run_trial("avoidance", "rnql-pa", 0, TINY, str(tmp_path))
    assert set(res["tests"]) == {f"{w}/{s}" for w in P.AVOIDANCE_TEST_WORLDS for s in P.NAV_STARTS}
    assert all(1 <= t["steps"] <= TINY.success_steps for t in res["tests"].values())
    assert res["checkpoint"] == str(pathlib.Path("checkpoints", "rnql-pa", "avoidance_rnql_lsqi_seed0.pt"))
    net, meta = load_module(P.checkpoint_path(res, tmp_path), task="avoidance")
    assert meta["config"]["covariance"] == "per_action" and net.num_hidden == TINY.num_hidden
    json.dumps(res)  # a record is plain data
    goal = P.run_trial("goal_seeking", "bpql", 1, TINY, str(tmp_path))
    assert set(goal["tests"]) == {"train", *P.GOAL_TEST_STARTS}
    assert P.checkpoint_path(goal, tmp_path).is_file()


@pytest.mark.parametrize("message, failure", [("H0^T H0 is singular (numerical rank 9 < L = 10)", "init"),
                                              ("P0 is not positive definite in float64: H0 is too large", "init"),
                                              ("update is numerically unsafe (lambda_f + h^T P h = -1)", "numerical")])
def test_a_failed_original_start_is_recorded_not_raised(tmp_path, monkeypatch, message, failure):
    from torchrl_rnql.experiments import training

    def fail(cfg, out, **kwargs):
        raise ValueError(message)

    monkeypatch.setattr(training, "train", fail)
    res = P.run_trial("avoidance", "rnql-pa-original", 4, TINY, str(tmp_path))
    assert res["failure"] == failure and res["init_failed"] == (failure == "init") and not res["converged"]
    assert res["checkpoint"] == "" and res["tests"] == {} and res["error"] == message
    row = _row(tables.training_table([res], "avoidance", ["rnql-pa-original"]), P.ALGORITHMS["rnql-pa-original"][1])
    assert row[1] == ("0/1 (1 could not initialise)" if failure == "init" else "0/1 (1 lost P's positive definiteness)")


def test_another_value_error_is_raised(tmp_path, monkeypatch):
    from torchrl_rnql.experiments import training

    def fail(cfg, out, **kwargs):
        raise ValueError("something else")

    monkeypatch.setattr(training, "train", fail)
    with pytest.raises(ValueError, match="something else"):
        P.run_trial("avoidance", "rnql", 0, TINY, str(tmp_path))


def _structure(record):
    """A record's keys and value types, its tests' too (a failed record has no tests)."""
    tests = {k: {f: type(v).__name__ for f, v in t.items()} for k, t in record["tests"].items()}
    return [(k, type(v).__name__) for k, v in record.items() if k != "tests"], tests


def test_a_batch_of_trials_records_what_run_trial_records(tmp_path):
    """Two seeds trained as one batch, then tested: run_trial's keys, types, tests and checkpoint layout."""
    batch = P.run_trial_batch("avoidance", "rnql-pa", [1, 0], TINY, str(tmp_path / "batch"))
    alone = P.run_trial("avoidance", "rnql-pa", 0, TINY, str(tmp_path / "alone"))
    assert [r["seed"] for r in batch] == [1, 0]  # in the order of the seeds asked for
    for res in batch:
        assert _structure(res) == _structure(alone)
        name = f"avoidance_rnql_lsqi_seed{res['seed']}.pt"
        assert res["checkpoint"] == str(pathlib.Path("checkpoints", "rnql-pa", name))
        assert all(1 <= t["steps"] <= TINY.success_steps for t in res["tests"].values())
        net, meta = load_module(P.checkpoint_path(res, tmp_path / "batch"), task="avoidance")
        assert meta["config"]["seed"] == res["seed"] and meta["config"]["covariance"] == "per_action"
        assert P.evaluate_trial(dict(res, tests={}), TINY, str(tmp_path / "batch")) == res  # tests replay exactly
        json.dumps(res)
    goal = P.run_trial_batch("goal_seeking", "bpql", [0], TINY, str(tmp_path / "batch"))[0]
    assert _structure(goal) == _structure(P.run_trial("goal_seeking", "bpql", 0, TINY, str(tmp_path / "alone")))
    assert P.checkpoint_path(goal, tmp_path / "batch").is_file()


def test_a_converged_trials_last_check_stands_for_its_test_from_the_check_start(tmp_path):
    """The tests simple/nav_1..4 of a converged avoidance trial are its last stop-rule check (all four
    starts), not run again: running them again gives the same records."""
    trained = P.train_trial_batch("avoidance", "rnql", [2, 3, 4, 7], TINY, str(tmp_path))
    converged = [r for r in trained if r["converged"]]
    assert converged  # 4 of 4 when this test was written
    for r in trained:
        tested = P.evaluate_trial(r, TINY, str(tmp_path))
        assert tested == P.evaluate_trial(r, TINY, str(tmp_path), rerun_check=True)
        if r["converged"]:
            for start in P.NAV_STARTS:
                test = tested["tests"][f"simple/{start}"]
                track = test.pop("track")  # the check's compact trajectory: a point every TRACK_EVERY steps
                assert test == dict(steps=TINY.success_steps, collision=False, stalled=False)
                assert len(track) == TINY.success_steps // TRACK_EVERY and all(
                    len(p) == 2 and all(isinstance(v, int) for v in p) for p in track)


@pytest.mark.parametrize("message, failure", [
    ("learner {i}: H0^T H0 is singular (numerical rank 9 < L = 10)", "init"),
    ("update is numerically unsafe (1 + h^T P h <= 0 or not finite) for learners [{i}]; nothing changed", "numerical"),
])
def test_a_failing_learner_is_recorded_and_the_others_train_on(tmp_path, monkeypatch, message, failure):
    """Seeds 1 and 3 fail in every batch they are in (as a learner fails with its own data): the batch
    is trained again without them, the other seeds' records are those of a batch without them."""
    from torchrl_rnql.experiments import batched_training

    real, batches = batched_training.train_batch, []

    def train_batch(cfgs, out, **kwargs):
        seeds = [c.seed for c in cfgs]
        batches.append(seeds)
        bad = [i for i, s in enumerate(seeds) if s in (1, 3)]
        if bad:
            raise ValueError(message.format(i=bad[0]) if len(bad) == 1 or failure == "init"
                             else message.replace("[{i}]", str(bad)))
        return real(cfgs, out, **kwargs)

    monkeypatch.setattr(batched_training, "train_batch", train_batch)
    res = P.run_trial_batch("avoidance", "rnql-pa-original", [0, 1, 2, 3], TINY, str(tmp_path))
    assert [r["seed"] for r in res] == [0, 1, 2, 3]
    assert batches[-1] == [0, 2] and len(batches) == (3 if failure == "init" else 2)
    for r in (res[1], res[3]):
        assert r["failure"] == failure and r["init_failed"] == (failure == "init") and not r["converged"]
        assert r["checkpoint"] == "" and r["tests"] == {} and r["train_steps"] == 0
        assert not r["error"].startswith("learner")  # the message as train() gives it for the seed alone
    for r in (res[0], res[2]):
        assert r["failure"] == "" and len(r["tests"]) == 12 and P.checkpoint_path(r, tmp_path).is_file()
    assert _structure(res[1]) == _structure(_failed_like(tmp_path, monkeypatch))
    table = tables.training_table(res, "avoidance", ["rnql-pa-original"])
    assert ("(2 could not initialise)" if failure == "init" else "(2 lost P's positive definiteness)") in table


def _failed_like(tmp_path, monkeypatch):
    from torchrl_rnql.experiments import training

    def fail(cfg, out, **kwargs):
        raise ValueError("H0^T H0 is singular")

    monkeypatch.setattr(training, "train", fail)
    return P.run_trial("avoidance", "rnql-pa-original", 1, TINY, str(tmp_path / "alone"))


def test_a_batch_error_that_names_no_learner_is_found_one_seed_at_a_time(tmp_path, monkeypatch):
    from torchrl_rnql.experiments import batched_training

    real = batched_training.train_batch

    def train_batch(cfgs, out, **kwargs):
        if any(c.seed == 2 for c in cfgs):
            raise ValueError("update is numerically unsafe")
        return real(cfgs, out, **kwargs)

    monkeypatch.setattr(batched_training, "train_batch", train_batch)
    res = P.train_trial_batch("goal_seeking", "rnql", [0, 2], TINY, str(tmp_path))
    assert [r["failure"] for r in res] == ["", "numerical"] and res[0]["tests"] == {}  # not tested yet


def test_another_error_of_a_batch_is_raised(tmp_path, monkeypatch):
    from torchrl_rnql.experiments import batched_training

    def train_batch(cfgs, out, **kwargs):
        raise ValueError("learner 0: P0 has the wrong shape")

    monkeypatch.setattr(batched_training, "train_batch", train_batch)
    with pytest.raises(ValueError, match="wrong shape"):
        P.run_trial_batch("avoidance", "rnql", [0, 1], TINY, str(tmp_path))


# -------------------------------------------------------------------------------------- end to end
def test_reproduce_writes_everything_under_out_then_re_renders_from_its_trials(tmp_path, monkeypatch):
    """A tiny run end to end in a fresh directory (about 20 s on 2 cores), then --from_trials twice:
    from the run (figures redrawn from its modules) and from the records folder alone (page only)."""
    monkeypatch.chdir(tmp_path)
    lines = []
    page = reproduce(quick=True, trials=1, workers=1, out="run", log=lines.append, protocol=TINY)
    run = tmp_path / "run"
    assert page == pathlib.Path("run", "results.md")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # nothing in the cwd but out
    assert sorted(p.name for p in run.iterdir()) == ["checkpoints", "figures", "navigation.json", "protocol.json",
                                                    "results", "results.md", "run.json", "trials.jsonl"]
    assert sorted(p.name for p in (run / "results").iterdir()) == ["navigation.json", "run.json", "trials.jsonl"]
    figures = sorted(p.name for p in (run / "figures").iterdir())
    assert len(figures) == 13 + ("learning_curves.png" in figures)  # one for each of the paper's Figs. 5-17
    assert "fig05_avoidance_rnql.png" in figures and "fig17_navigation_baseline.png" in figures
    records = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines()]
    assert len(records) == len(P.AVOIDANCE_ALGOS) + len(P.GOAL_ALGOS)
    for r in records:
        assert not pathlib.Path(r["checkpoint"]).is_absolute() and (run / r["checkpoint"]).is_file()
    assert len(list((run / "checkpoints").rglob("*.pt"))) == len(records)  # rnql and rnql-pa do not collide
    record = json.loads((run / "run.json").read_text())
    assert (run / "results" / "run.json").read_bytes() == (run / "run.json").read_bytes()
    assert record["protocol"] == dict(vars(TINY), trials=1) and record["command"] == "rnql-reproduce"
    from torchrl_rnql.experiments.tuning import load_tuning

    # an untuned protocol records no tuning (a tuned one records the shipped record it applied)
    assert (record["commit"], record["dirty"], record["quick"], record["tuning"]) == ("unknown", False, True, None)
    assert load_tuning() is not None  # the shipped choice exists; TINY leaves it out on purpose
    assert {"torch", "torchrl", "cpu", "cores"} <= set(record["environment"])
    unit = {(u["kind"], u["algo"]): u for u in record["units"]}[("avoidance", "rnql")]
    assert unit["config"]["num_hidden"] == TINY.num_hidden and unit["config"]["covariance"] == "shared"
    nav = json.loads((run / "navigation.json").read_text())
    assert len(nav) == len(P.NAV_ALGOS) * 16
    # the pool's navigation runs are navigate_all's, in its order
    proto = dataclasses.replace(TINY, trials=1)
    assert nav == P.navigate_all(sorted(records, key=lambda r: (r["kind"], r["algo"], r["seed"])), proto, run)
    text = page.read_text()
    assert text.startswith("> **Smoke run") and "confirmed**" not in text
    assert "Produced by `rnql-reproduce`" in text and "1 trials per algorithm and task, seeds 0-0" in text
    assert "](figures/fig05_avoidance_rnql.png)" in text
    assert any(line.startswith(f"wrote run/trials.jsonl ({len(records)} trials)") for line in lines)
    assert lines[-1].startswith("wrote run/results.md")

    # --from_trials from the run, the page elsewhere (as a maintainer regenerates docs/results.md)
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    lines.clear()
    moved = reproduce(from_trials=True, out="run", page="site/results.md", command="ignored", log=lines.append)
    assert moved == pathlib.Path("site", "results.md")
    assert moved.read_text() == text  # the same page, the run's own command and commit
    assert sorted(p.name for p in (tmp_path / "site" / "figures").iterdir()) == figures
    for name in figures:  # the figures are deterministic
        assert (tmp_path / "site" / "figures" / name).read_bytes() == (run / "figures" / name).read_bytes(), name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "site"]
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()} == before  # the run is untouched
    assert lines == [f"wrote the records in {pathlib.Path('site', 'results')}", f"wrote {len(figures)} figures in site/figures",
                     "wrote site/results.md (%.1f min of wall time when the trials ran)" % (record["wall_s"] / 60)]
    # from the records folder alone (no modules): the same page, the figures left as they are
    lines.clear()
    reproduce(from_trials=True, out="site/results", page="site/results.md", log=lines.append)
    assert moved.read_text() == text and sum(line.startswith("not drawn:") for line in lines) == 13


def test_from_trials_without_a_run_names_the_missing_records(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no finished run in .*empty \(missing run.json, trials.jsonl"):
        reproduce(from_trials=True, out=tmp_path / "empty")
    assert not (tmp_path / "empty").exists()
    with pytest.raises(ValueError, match="quick, trials and protocol do not apply"):
        reproduce(from_trials=True, trials=3, out=tmp_path)
    with pytest.raises(ValueError, match="trials must be an int >= 1"):
        reproduce(trials=0, out=tmp_path / "o")
    with pytest.raises(ValueError, match="workers must be an int >= 1"):
        reproduce(workers=0, out=tmp_path / "o")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_rnql_per_action_learns_avoidance_with_the_reproduction_settings(tmp_path):
    """With the full protocol (50,000-step stop rule), RNQL with per-action P converges for most seeds
    (8 of 8 seeds in the measurements behind docs/results.md's settings)."""
    proto = P.Protocol()
    converged = 0
    for seed in range(3):
        res = P.run_trial("avoidance", "rnql-pa", seed, proto, str(tmp_path))
        converged += res["converged"]
        if res["converged"]:
            assert all(t["steps"] >= 1 for t in res["tests"].values())
            assert res["tests"]["simple/nav_1"]["steps"] == proto.success_steps
    assert converged >= 2
