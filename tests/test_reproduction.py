"""The reproduction (``rnql-reproduce``): the protocol's trials, the tables and verdicts, the results page."""
import copy
import dataclasses
import json
import math
import pathlib

import pytest

from torchrl_rnql.experiments import protocol as P
from torchrl_rnql.experiments.checkpoints import load_module
from torchrl_rnql.experiments.report import tables
from torchrl_rnql.experiments.report.page import environment_record, git_commit, render_results, write_results
from torchrl_rnql.experiments.report.verdicts import verdicts
from torchrl_rnql.experiments.reproduction import reproduce

REPO = pathlib.Path(__file__).resolve().parents[1]
TINY = P.Protocol(trials=1, avoidance_steps=300, goal_steps=300, success_steps=200, goal_check_steps=100,
                  nav_steps=100, check_every=100, num_hidden=10)
ENV = dict(python="3", torch="t", torchrl="r", tensordict="d", gymnasium="g", pymunk="p", numpy="n",
           cpu="cpu", cores=2, commit="abc")
CAP = 50_000


# ------------------------------------------------------------------------------ synthetic records
def _avoidance(algo, seed, *, converged=True, steps=1000, time_s=1.0, at_cap=True, failure=""):
    tests = {f"{w}/{s}": dict(steps=CAP if at_cap else 1234, collision=not at_cap)
             for w in P.AVOIDANCE_TEST_WORLDS for s in P.NAV_STARTS}
    return dict(kind="avoidance", algo=algo, seed=seed, converged=converged and not failure,
                init_failed=failure == "init", failure=failure, train_steps=0 if failure else steps,
                train_time_s=math.nan if failure else time_s, checkpoint="" if failure else "x",
                tests={} if failure else tests)


def _goal(algo, seed, *, converged=True, steps=500, time_s=2.0, moving=100, reached=True):
    tests = {s: dict(steps=moving, reached=reached) for s in ["train", *P.GOAL_TEST_STARTS]}
    return dict(kind="goal_seeking", algo=algo, seed=seed, converged=converged, init_failed=False, failure="",
                train_steps=steps, train_time_s=time_s, checkpoint="x", tests=tests)


def _nav(algo, seed, world, goal, start, reached=True, collision=False):
    return dict(algo=algo, seed=seed, world=world, goal=goal or "goal", start=start, reached=reached,
                collision=collision, steps=100)


def _paper_like():
    """Three seeds in which every one of the paper's claims holds."""
    results = []
    for seed in range(3):
        results += [_avoidance("rnql", seed, steps=250 * (seed + 1)), _avoidance("rnql-pa", seed, steps=300),
                    _avoidance("rnql-pa-original", seed, steps=2000),
                    _avoidance("bpql", seed, steps=5000, time_s=9.0, at_cap=False)]
        results += [_goal("rnql", seed, steps=400, moving=90), _goal("rnql-pa", seed, steps=400, moving=80),
                    _goal("bpql", seed, steps=900, time_s=5.0, moving=150)]
    nav = [_nav(a, s, w, g, st, reached=a != "bpql" or w == "simple")
           for a in P.NAV_ALGOS for s in range(3) for w, g in P.NAV_CASES for st in P.NAV_STARTS]
    return results, nav


def _row(table: str, label: str) -> list[str]:
    (line,) = [ln for ln in table.splitlines() if ln.startswith(f"| {label} |")]
    return [c.strip() for c in line.strip("|").split("|")]


# ------------------------------------------------------------------------------------------ tables
def test_training_table_counts_converged_trials_and_failures():
    results, _ = _paper_like()
    results[0]["converged"] = False  # rnql seed 0 (250 steps) did not converge: left out of the means
    results = [r for r in results if not (r["algo"] == "rnql-pa-original" and r["seed"] == 2)]
    results.append(_avoidance("rnql-pa-original", 2, failure="init"))
    results.append(_avoidance("rnql-pa-original", 3, failure="numerical"))
    table = tables.training_table(results, "avoidance", P.AVOIDANCE_ALGOS)
    rnql = _row(table, P.ALGORITHMS["rnql"][1])
    assert rnql[1] == "2/3"
    assert rnql[2] == "625 ± 177"  # mean and STD of 500 and 750 (ddof=1)
    assert rnql[3] == "1: 500"  # the closest trial: a tie goes to the lower seed
    assert rnql[6] == "500"  # every trial, the non-converged one at the steps it ran
    original = _row(table, P.ALGORITHMS["rnql-pa-original"][1])
    assert original[1] == "2/4 (1 could not initialise; 1 lost P's positive definiteness)"
    assert original[6] == "2,000"  # failed trials did not start: not in the every-trial mean
    assert "could not initialise" not in _row(table, "BPQL")[1]
    assert len(table.splitlines()) == 2 + 4
    # an algorithm without records is left out
    assert len(tables.training_table(results, "goal_seeking", ["rnql", "rnql-pa-original"]).splitlines()) == 3


def test_moving_time_goal_and_navigation_tables_count_runs():
    results, nav = _paper_like()
    results[3]["tests"]["maze/nav_2"] = dict(steps=CAP, collision=False)  # one BPQL run reaches the cap
    moving = tables.moving_time_table(results, ["rnql", "bpql"], CAP)
    # maze: (11 x 1,234 + 50,000) / 12 = 5,298
    assert _row(moving, "BPQL")[1:] == ["1,234 / 0 of 12 / 12", "1,234 / 0 of 12 / 12", "5,298 / 1 of 12 / 11"]
    assert _row(moving, P.ALGORITHMS["rnql"][1])[1] == "50,000 / 12 of 12 / 0"

    results[-1]["tests"]["test_2"] = dict(steps=10, reached=False)  # BPQL seed 2 misses test_2
    goal = tables.goal_steps_table(results, P.GOAL_ALGOS)
    assert _row(goal, "BPQL")[1:] == ["150 (3/3)", "150 (3/3)", "150 (2/3)", "150 (3/3)", "150 (3/3)"]
    assert _row(goal, P.ALGORITHMS["rnql-pa"][1])[1] == "80 (3/3)"

    nav[0] = dict(nav[0], reached=False, collision=True)  # rnql-pa seed 0, simple, nav_1
    table = tables.navigation_table(nav)
    assert _row(table, P.ALGORITHMS["rnql-pa"][1])[1:] == (["11/12 reached, 1 collisions"]
                                                          + ["12/12 reached, 0 collisions"] * 3)
    assert _row(table, "BPQL")[1:] == ["12/12 reached, 0 collisions"] + ["0/12 reached, 0 collisions"] * 3
    per_start = tables.navigation_start_table(nav, "rnql-pa")
    assert _row(per_start, "simple (goal)")[1:] == ["2/3", "3/3", "3/3", "3/3"]
    assert _row(per_start, "maze (far)")[1:] == ["3/3"] * 4


# ---------------------------------------------------------------------------------------- verdicts
def test_every_claim_is_confirmed_on_paper_like_records():
    results, nav = _paper_like()
    v = verdicts(results, nav, CAP)
    assert {k for k, (ok, _) in v.items() if not ok} == set()
    assert len(v) == 14
    assert v["generalisation_rnql"][1] == "complex: 12/12 runs at 50,000; maze: 12/12 runs at 50,000"
    assert v["nav_bpql_simple_only"][1] == "simple 12/12, complex+maze 0/36"


@pytest.mark.parametrize("change, flipped", [
    # BPQL converges in fewer steps than RNQL: the step and time claims fall for both RNQL variants
    (lambda rs, nav: [r.update(train_steps=100, train_time_s=0.1) for r in rs if r["kind"] == "avoidance"
                      and r["algo"] == "bpql"], {"avoidance_steps_rnql", "avoidance_steps_rnql-pa",
                                                 "avoidance_time_rnql", "avoidance_time_rnql-pa"}),
    # one RNQL (shared P) test run in the maze ends early: no longer "every run at the cap"
    (lambda rs, nav: rs[0]["tests"]["maze/nav_3"].update(steps=49_999), {"generalisation_rnql"}),
    # the original OS-ELM start converges faster than LSQI
    (lambda rs, nav: [r.update(train_steps=10) for r in rs if r["algo"] == "rnql-pa-original"], {"lsqi_faster"}),
    # an original start that never converges (no mean) still loses to LSQI: nothing flips
    (lambda rs, nav: [r.update(converged=False) for r in rs if r["algo"] == "rnql-pa-original"], set()),
    # RNQL per-action P needs more moving steps than BPQL from one start
    (lambda rs, nav: [r["tests"]["test_3"].update(steps=500) for r in rs if r["algo"] == "rnql-pa"
                      and r["kind"] == "goal_seeking"], {"goal_moving_rnql-pa"}),
    # one combined-navigation run of RNQL per-action P misses the goal
    (lambda rs, nav: nav[5].update(reached=False), {"nav_all_rnql-pa"}),
    # BPQL also reaches a goal in the maze: no longer "the simple world only" ...
    (lambda rs, nav: [r.update(reached=True) for r in nav if r["algo"] == "bpql"], {"nav_bpql_simple_only"}),
    # ... nor when it fails in the simple world
    (lambda rs, nav: [r.update(reached=False) for r in nav if r["algo"] == "bpql"], {"nav_bpql_simple_only"}),
])
def test_a_verdict_flips_when_the_records_change(change, flipped):
    results, nav = copy.deepcopy(_paper_like())
    change(results, nav)
    v = verdicts(results, nav, CAP)
    assert {k for k, (ok, _) in v.items() if not ok} == flipped


def test_goal_steps_verdict_needs_fewer_steps_over_every_trial_too():
    results, nav = _paper_like()
    # RNQL (shared P) converges faster when it converges, but rarely: over every trial it is slower
    for r in results:
        if r["kind"] == "goal_seeking" and r["algo"] == "rnql":
            r.update(converged=r["seed"] == 0, train_steps=100 if r["seed"] == 0 else 5000)
    v = verdicts(results, nav, CAP)
    assert not v["goal_steps_rnql"][0] and v["goal_steps_rnql-pa"][0]
    assert v["goal_steps_rnql"][1].startswith("converged trials: 100 vs 900 steps; every trial: 3,367 vs 900")


# -------------------------------------------------------------------------------------------- page
def _tables(text):
    found, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            found.append(current)
            current = []
    return found


def test_results_page_is_well_formed_and_written_atomically(tmp_path):
    results, nav = _paper_like()
    results[0]["converged"] = False
    path = tmp_path / "docs" / "results.md"
    text = write_results(path, results, nav, P.Protocol(trials=3), command="rnql-reproduce --trials 3", wall_s=90.0,
                         env=ENV, figures=["a.png", "b.png"], fig_rel="figures")
    assert path.read_text() == text
    assert [p.name for p in path.parent.iterdir()] == ["results.md"]  # no temporary file left behind
    found = _tables(text)
    assert len(found) == 9  # Tables 2 and 3 (two each), 4, 5, navigation and its two per-start tables
    for table in found:
        assert len({row.count("|") for row in table}) == 1, table  # every row has the header's columns
        assert set(table[1].replace("|", "")) == {"-"}
    assert _row("\n".join(found[0]), P.ALGORITHMS["rnql"][1])[1] == "2/3"  # Table 2: seed 0 did not converge
    assert "Produced by `rnql-reproduce --trials 3` in 1.5 minutes" in text and "commit `abc`." in text
    assert "seeds 0-2" in text and "re-rendered" not in text
    assert "![a.png](figures/a.png)\n![b.png](figures/b.png)\n" in text
    assert text.count("**confirmed**") == 14 and "**not confirmed**" not in text
    assert "spec" not in text


def test_results_page_says_when_it_was_re_rendered():
    results, nav = _paper_like()
    kwargs = dict(command="c", wall_s=60.0, figures=[], fig_rel="figures")
    text = render_results(results, nav, P.Protocol(trials=3), env=dict(ENV, run_commit="0ld"), **kwargs)
    assert "commit `0ld`. The tables and figures were re-rendered from that run's saved trials at commit `abc`" in text
    nav[0]["reached"] = False
    text = render_results(results, nav, P.Protocol(trials=3), env=ENV, **kwargs)
    assert text.count("**not confirmed**") == 1 and "- RNQL per-action P reaches every goal: **not confirmed**" in text


def test_environment_record_outside_a_git_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = environment_record()
    assert env["commit"] == "unknown"
    assert {"python", "torch", "torchrl", "tensordict", "gymnasium", "pymunk", "numpy", "cpu", "cores"} <= set(env)
    if (REPO / ".git").exists():
        assert git_commit(REPO) != "unknown"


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
    """The test simple/nav_1 of a converged avoidance trial is its last stop-rule check, not run again:
    running it again gives the same record."""
    trained = P.train_trial_batch("avoidance", "rnql", [2, 3, 4, 7], TINY, str(tmp_path))
    converged = [r for r in trained if r["converged"]]
    assert converged  # 4 of 4 when this test was written
    for r in trained:
        tested = P.evaluate_trial(r, TINY, str(tmp_path))
        assert tested == P.evaluate_trial(r, TINY, str(tmp_path), rerun_check=True)
        if r["converged"]:
            assert tested["tests"]["simple/nav_1"] == dict(steps=TINY.success_steps, collision=False)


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
    """A tiny run end to end in a fresh directory (about 15 s on 2 cores), then --from-trials (about 5 s)."""
    monkeypatch.chdir(tmp_path)
    lines = []
    page = reproduce(quick=True, trials=1, workers=1, out="run", log=lines.append, protocol=TINY)
    run = tmp_path / "run"
    assert page == pathlib.Path("run", "results.md")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # nothing in the cwd but out
    assert sorted(p.name for p in run.iterdir()) == ["checkpoints", "figures", "navigation.json", "results.md",
                                                    "run.json", "trials.jsonl"]
    figures = sorted(p.name for p in (run / "figures").iterdir())
    assert figures == ["avoidance_trajectories.png", "goal_seeking_trajectories.png", "navigation_bpql.png",
                       "navigation_rnql-pa.png", "navigation_rnql.png"]
    records = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines()]
    assert len(records) == len(P.AVOIDANCE_ALGOS) + len(P.GOAL_ALGOS)
    for r in records:
        assert not pathlib.Path(r["checkpoint"]).is_absolute() and (run / r["checkpoint"]).is_file()
    assert len(list((run / "checkpoints").rglob("*.pt"))) == len(records)  # rnql and rnql-pa do not collide
    record = json.loads((run / "run.json").read_text())
    assert record["protocol"] == dict(vars(TINY), trials=1) and record["command"] == "rnql-reproduce"
    assert record["commit"] == "unknown"  # not a git repository
    nav = json.loads((run / "navigation.json").read_text())
    assert len(nav) == len(P.NAV_ALGOS) * 16
    # the pool's navigation runs are navigate_all's, in its order
    proto = dataclasses.replace(TINY, trials=1)
    assert nav == P.navigate_all(sorted(records, key=lambda r: (r["kind"], r["algo"], r["seed"])), proto, run)
    text = page.read_text()
    assert "Produced by `rnql-reproduce`" in text and "1 trials per algorithm, seeds 0-0" in text
    assert "![navigation_rnql.png](figures/navigation_rnql.png)" in text
    assert any(line.startswith("wrote run/trials.jsonl (7 trials)") for line in lines)
    assert lines[-1].startswith("wrote run/results.md")

    # --from-trials, with the page elsewhere (as a maintainer regenerates docs/results.md)
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    lines.clear()
    moved = reproduce(from_trials=True, out="run", page="site/results.md", command="ignored", log=lines.append)
    assert moved == pathlib.Path("site", "results.md")
    assert moved.read_text() == text  # the same page, the run's own command and commit
    assert sorted(p.name for p in (tmp_path / "site" / "figures").iterdir()) == figures
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "site"]
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()} == before  # the run is untouched
    assert lines == ["wrote 5 figures in site/figures",
                     "wrote site/results.md (%.1f min of wall time when the trials ran)" % (record["wall_s"] / 60)]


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
