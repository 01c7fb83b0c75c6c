"""Suite v2 (issue 22): every run trains its whole budget, judged by the held-out final score, with the
learning-curve metrics of records.curve_metrics; the report's v2 table (torchrl_rnql.bench)."""
import json
import math

import pytest

from torchrl_rnql.bench import gym_runs, records, report, report_v2, suite
from torchrl_rnql.bench.cli import bench_main
from torchrl_rnql.bench.records import BenchError, curve_metrics, v2_record
from torchrl_rnql.bench.tasks import THRESHOLDS

V2_FIELDS = {"protocol", "final_score", "solved", "frames_to_threshold", "auc", "stays_solved", "wall_s", "alone",
             "batch", "batched_wall_per_run_s", "frames", "budget", "curve"}


def test_curve_metrics_never_hit():
    m = curve_metrics([(1000, 10.0), (2000, 30.0), (3000, 20.0)], 475.0)
    assert m == dict(frames_to_threshold=None, auc=20.0, stays_solved=None)


def test_curve_metrics_hit_then_drop():
    m = curve_metrics([[1000, 100.0], [2000, 480.0], [3000, 300.0], [4000, 500.0], [5000, 120.0]], 475.0)
    assert m["frames_to_threshold"] == 2000
    assert m["auc"] == pytest.approx((100 + 480 + 300 + 500 + 120) / 5)
    assert m["stays_solved"] == pytest.approx(1 / 3)  # 3000, 4000, 5000 after the hit: only 4000 still >= 475


def test_curve_metrics_hit_at_the_first_evaluation_and_at_the_threshold_exactly():
    m = curve_metrics([(1000, 475.0), (2000, 500.0), (3000, 475.0)], 475.0)  # ">=": the threshold itself counts
    assert m == dict(frames_to_threshold=1000, auc=pytest.approx(1450 / 3), stays_solved=1.0)
    # a hit at the last evaluation: no evaluation after it to judge, so stays_solved is None (not 1 or 0)
    assert curve_metrics([(1000, 1.0), (2000, 500.0)], 475.0)["stays_solved"] is None
    # Acrobot's negative returns: -100 is solved, -101 is not
    assert curve_metrics([(1, -101.0), (2, -100.0), (3, -150.0)], -100.0)["frames_to_threshold"] == 2


def test_curve_metrics_refuse_an_empty_curve():
    with pytest.raises(ValueError, match="empty curve"):
        curve_metrics([], 475.0)


def test_v2_keys_are_apart_from_v1_and_alone_apart_from_batched():
    base = dict(task="CartPole-v1", algo="rnql", seed=3)
    assert records.key(base) == ("CartPole-v1", "rnql", 3)  # v1 records keep their key
    assert records.key(dict(base, protocol="v2", alone=False)) == records.run_key("CartPole-v1", "rnql", 3, "v2")
    assert records.key(dict(base, protocol="v2", alone=True)) == ("CartPole-v1", "rnql", 3, "v2-alone")


def _v2(path, *extra, seeds=("1000", "1001")):
    return bench_main(["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--seeds", *seeds, "--frames",
                       "2000", "--eval_every", "1000", "--records", str(path), "--progress", "false",
                       "--protocol", "v2", *extra])


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.integration
def test_v2_default_budgets_are_the_targets_budgets():
    from torchrl_rnql.bench.protocol_v2 import TARGETS
    from torchrl_rnql.bench.tasks import default_frames

    for task, _, budget in TARGETS:
        if budget is not None:
            for algo in ("rnql", "rnql-robust", "bpql", "dqn"):
                assert default_frames(task, algo, "v2") == budget, (task, algo)
    assert default_frames("Acrobot-v1", "rnql-robust", "v2") == 50_000
    assert default_frames("Acrobot-v1", "rnql-robust") == 100_000  # v1 history keeps its budget
    assert default_frames("Acrobot-v1", "sb3-dqn", "v2") == 100_000  # the peers keep the zoo's


def test_a_tiny_v2_batch_trains_its_whole_budget_after_a_solve(tmp_path, monkeypatch):
    # a threshold every greedy CartPole episode reaches: each learner is solved at its first evaluation
    monkeypatch.setattr(gym_runs, "THRESHOLDS", dict(THRESHOLDS, **{"CartPole-v1": 5.0}))
    path = tmp_path / "v2.jsonl"
    assert _v2(path) == 0
    recs = _lines(path)
    assert [r["seed"] for r in recs] == [1000, 1001]
    for r in recs:
        assert V2_FIELDS <= set(r) and r["protocol"] == "v2" and r["threshold"] == 5.0
        assert r["frames"] == r["budget"] == 2000  # not stopped at the solve at frame 1000
        assert [f for f, _ in r["curve"]] == [1000, 2000]
        assert r["frames_to_threshold"] == r["frames_to_solve"] == 1000 and r["stays_solved"] == 1.0
        assert math.isfinite(r["final_score"]) and r["solved"] == (r["final_score"] >= 5.0)
        assert r["auc"] == pytest.approx(sum(v for _, v in r["curve"]) / 2)
        assert r["batch"]["n"] == 2 and r["batch"]["seeds"] == [1000, 1001] and r["alone"] is False
        assert r["batched_wall_per_run_s"] == pytest.approx(r["batch"]["wall_s"] / 2, abs=1e-3)
        assert 0 < r["wall_s"] == pytest.approx(r["batch"]["wall_s"], abs=1e-3)
    assert recs[0]["curve"] != recs[1]["curve"] or recs[0]["final_score"] != recs[1]["final_score"]

    def no_run(*args, **kwargs):
        raise AssertionError("a finished v2 run was run again")

    monkeypatch.setattr(gym_runs, "run_gym_batch", no_run)
    assert _v2(path) == 0  # the second call finds both v2 runs
    assert len(_lines(path)) == 2


def test_alone_runs_each_seed_as_its_own_batch_and_a_v1_record_does_not_hide_a_v2_run(tmp_path, monkeypatch):
    calls = []

    def fake_batch(task, algo, seeds, budget, eval_every, progress, robust, overrides, tuned, tuning_dir,
                   protocol, alone):
        calls.append((list(seeds), protocol, alone))
        return [v2_record(task, algo, s, curve=[(1000, 9.0), (2000, 9.0)], final_score=9.0, threshold=475.0,
                          wall_s=1.0, budget=budget, frames=budget, alone=alone,
                          batch=dict(seeds=list(seeds), n=len(seeds), wall_s=1.0)) for s in seeds]

    monkeypatch.setattr(gym_runs, "run_gym_batch", fake_batch)
    path = tmp_path / "v2.jsonl"
    path.write_text(json.dumps(dict(task="CartPole-v1", algo="rnql-robust", seed=1000, solved=True)) + "\n")  # v1
    assert _v2(path, "--alone") == 0
    assert calls == [([1000], "v2", True), ([1001], "v2", True)]
    assert _v2(path) == 0  # batched v2 runs of the same seeds are other runs than the alone ones
    assert calls[2:] == [([1000, 1001], "v2", False)]
    assert len(_lines(path)) == 5
    assert _v2(path, "--alone") == 0 and len(calls) == 3  # all done


def test_robot_tasks_alone_train_each_seed_by_itself_as_runs_of_their_own(tmp_path, monkeypatch):
    from torchrl_rnql.bench import robot_runs

    calls = []

    def fake_robot(task, algo, seeds, budget, success_steps, modules, robust=None):
        calls.append(list(seeds))
        return [records.record(task, algo, s, solved=True, frames_to_solve=10, final=1.0, threshold=1.0, wall_s=1.0,
                       curve=[(10, 1.0)], budget=budget) for s in seeds]

    monkeypatch.setattr(robot_runs, "run_robot", fake_robot)
    path = tmp_path / "robot.jsonl"
    o = dict(tasks=["RNQL/GoalSeeking-v0"], algos=["rnql"], seeds=[2000, 2001], records=str(path), progress=False)
    suite.run_suite(suite.SuiteOptions(**o, alone=True))
    assert calls == [[2000], [2001]] and all(r["alone"] for r in _lines(path))
    suite.run_suite(suite.SuiteOptions(**o))  # the batched runs of the same seeds are other runs
    assert calls[2:] == [[2000, 2001]] and len(_lines(path)) == 4
    suite.run_suite(suite.SuiteOptions(**o, alone=True))
    assert len(calls) == 3  # all done


@pytest.mark.parametrize("extra, match", [
    (["--protocol", "v3"], "--protocol: expected one of"),
    (["--alone"], "--alone: a v2 option"),
    (["--protocol", "v2", "--tasks", "RNQL/Avoidance-v0"], "--protocol v2 applies to the gym tasks"),
])
def test_v2_options_are_checked_before_any_run(tmp_path, extra, match):
    tasks = extra[extra.index("--tasks") + 1:] if "--tasks" in extra else ["CartPole-v1"]
    extra = extra[:extra.index("--tasks")] if "--tasks" in extra else extra
    o = suite.SuiteOptions(tasks=tasks, algos=["rnql"], seeds=[0], records=str(tmp_path / "r.jsonl"),
                           protocol=extra[1] if extra[0] == "--protocol" else "v1", alone="--alone" in extra)
    with pytest.raises(BenchError, match=match):
        suite.check(o)


@pytest.mark.integration
def test_the_per_seed_and_sb3_v2_runs_train_past_a_solve(monkeypatch):
    monkeypatch.setattr(gym_runs, "THRESHOLDS", dict(THRESHOLDS, **{"CartPole-v1": 5.0}))
    r = gym_runs.run_gym("CartPole-v1", "rnql-robust", 1000, 300, 100, 50, progress=False, protocol="v2")
    assert r["frames"] == 300 and [f for f, _ in r["curve"]] == [100, 200, 300] and r["alone"] is True
    assert r["frames_to_threshold"] == 100 and r["batch"] is None and math.isfinite(r["final_score"])
    pytest.importorskip("stable_baselines3")
    from torchrl_rnql.bench import sb3

    monkeypatch.setattr(sb3, "THRESHOLDS", dict(THRESHOLDS, **{"CartPole-v1": 5.0}))
    r = sb3.run_sb3("CartPole-v1", 1000, 600, 256, progress=False, algo="sb3-dqn", protocol="v2")
    assert r["frames"] == 768 and [f for f, _ in r["curve"]] == [256, 512, 768]  # rollouts of 256 steps
    assert r["frames_to_threshold"] == 256 and r["protocol"] == "v2" and r["alone"] is True


def _hand(task, algo, seed, final, curve, alone, n=None, wall=10.0, budget=25_000):
    batch = None if n is None else dict(seeds=list(range(n)), n=n, wall_s=wall)
    return v2_record(task, algo, seed, curve=curve, final_score=final, threshold=THRESHOLDS[task], wall_s=wall,
                     budget=budget, frames=budget, alone=alone, batch=batch)


def test_the_v2_table_from_hand_made_records(tmp_path):
    hit = [(1000, 100.0), (2000, 480.0), (3000, 300.0)]  # auc 293.3, stays 0
    held = [(1000, 480.0), (2000, 490.0), (3000, 500.0)]  # auc 490, stays 1
    runs = [_hand("CartPole-v1", "rnql-robust", s, f, c, False, n=4, wall=8.0)
            for s, f, c in [(0, 500.0, held), (1, 480.0, held), (2, 200.0, hit), (3, 100.0, [(1000, 9.0)])]]
    runs += [_hand("CartPole-v1", "rnql-robust", 0, 500.0, held, True, n=1, wall=5.0),  # seed 0 alone too
             _hand("CartPole-v1", "sb3-dqn", 0, 490.0, hit, True, wall=60.0, budget=50_000)]
    v1 = dict(task="CartPole-v1", algo="rnql", seed=0, solved=False, frames_to_solve=None, final_greedy_return=1.0,
              threshold=475.0, wall_s=1.0, curve=[[100, 1.0]], budget=100)
    lines = report_v2.section(runs + [v1])
    robust = next(ln for ln in lines if ln.startswith("| CartPole-v1 | rnql-robust |"))
    cols = [c.strip() for c in robust.strip("|").split("|")]
    # N (each seed once: the batched record), solved/N by the final score, median [IQR] of the final scores
    assert cols[2:5] == ["4 (smoke)", "2/4", "340.0 [175.0, 485.0]"]
    assert cols[5] == "1,000 [1,000, 1,500] (3/4 hit)"  # first hits at 1000, 1000, 2000; seed 3 never
    assert cols[6] == "391.7"  # median AUC of 490, 490, 293.3, 9
    assert cols[7] == "1.00"  # stays solved: 1, 1, 0 (seed 3 never hit: no value)
    assert cols[8] == "5.0 [5.0, 5.0] (N=1)" and cols[9] == "2.0 (batch of 4)"  # alone measured; batched: 8 s / 4
    sb3_row = next(ln for ln in lines if ln.startswith("| CartPole-v1 | sb3-dqn |"))
    assert "| 1/1 |" in sb3_row and "| 60.0 [60.0, 60.0] (N=1) | - |" in sb3_row
    assert not any("| rnql |" in ln for ln in lines)  # the v1 record is not in the v2 table
    # the targets: rnql-robust's solved count (open below 20 seeds), then against each peer on the task
    assert "- CartPole-v1: rnql-robust 2/4 solved within 25,000 frames (target 19/20): open (smoke)" in lines
    versus = next(ln for ln in lines if "against sb3-dqn" in ln)
    assert "success **missed** (50% against 100%)" in versus and "frames met (median 1,000 against 2,000)" in versus
    assert "wall alone met (median 5.0 s against 60.0 s (0.08x))" in versus
    # the machine's speed per cell: only records that carry meta.speed_ref_s count (none here)
    assert "- 6 records were made before the reference was recorded." in lines
    runs[4]["meta"] = {"speed_ref_s": 0.04}
    speed = report_v2.speed_lines({("CartPole-v1", "rnql-robust"): runs[:5]})
    assert speed == ["- CartPole-v1 rnql-robust: alone 1/1 records, median 0.0400 s [0.0400, 0.0400]",
                     "- 4 records were made before the reference was recorded."]
    runs[4]["meta"]["load_avg"] = [3.2, 2.0, 1.0]  # and the machine's load when the record ended, where recorded
    assert report_v2.speed_lines({("CartPole-v1", "rnql-robust"): runs[4:5]})[0].endswith(
        "[0.0400, 0.0400]; 1-min load at the end 3.2 [3.2, 3.2]")
    assert "No v2 record yet" in "\n".join(report_v2.section([v1]))
    assert not any(ln.startswith("| task |") for ln in report_v2.section([v1]))
    # the learning-curve quartiles: at each frame at least half the seeds evaluated at, over those seeds
    frames, q1, med, q3 = report_v2.curve_quartiles(report_v2.per_seed(runs[:4]))
    assert frames == [1000, 2000, 3000] and med == [290.0, 490.0, 500.0] and q1[0] == 77.25 and q3[2] == 500.0
    page = report.render(runs + [v1], tmp_path / "figures", tmp_path, "x.jsonl", tuning_dir=tmp_path / "none")
    assert "![CartPole-v1, suite v2](figures/v2_CartPole-v1.png)" in page
    assert (tmp_path / "figures" / "v2_CartPole-v1.png").read_bytes()[:4] == b"\x89PNG"
    assert "from the 7 run records" in page and "The 6 v2 records are in" in page
    history = page[page.index("## CartPole-v1"):]
    assert "| rnql | 1 (smoke) |" in history and "| rnql-robust | 0 | not run |" in history  # v1 tables: v1 only


@pytest.mark.integration
def test_the_robust_preset_solves_cartpole_under_the_final_criterion(tmp_path):
    """The preset's learning check (issue 22): rnql-robust on CartPole-v1, tuning seeds 1000 and 1001 (no
    reported seed), the default 25k-frame budget trained whole, judged by the held-out final score (20
    episodes on reset seeds no in-training evaluation uses), with v2's input scale "auto" (no per-task
    constant). Measured when written: 500.0 on both."""
    path = tmp_path / "v2.jsonl"
    assert bench_main(["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--seeds", "1000", "1001",
                       "--eval_every", "5000", "--records", str(path), "--progress", "false", "--protocol", "v2"]) == 0
    recs = _lines(path)
    assert [r["seed"] for r in recs] == [1000, 1001]
    for r in recs:  # in-training evaluations every 5k frames only (they are not the score): the test's time
        assert r["frames"] == r["budget"] == 25_000 and r["threshold"] == 475.0 and len(r["curve"]) == 5
        assert r["final_score"] >= 475.0 and r["solved"], r


def test_a_batch_cut_short_by_a_divergence_counts_its_seeds_runs_alone():
    """A batch stops when one learner diverges, so its other learners did not train their budget: each seed's
    run alone (the whole budget) counts instead, and the cut batch gives no batched wall."""
    held = [(1000, 480.0), (2000, 490.0)]
    cut = [dict(_hand("CartPole-v1", "bpql", s, 9.0, held[:1], False, n=2, wall=4.0), frames=1000,
                error="the Q-values of learners [1] became NaN or inf") for s in (0, 1)]
    alone = [_hand("CartPole-v1", "bpql", 0, 500.0, held, True, n=1, wall=3.0),
             dict(_hand("CartPole-v1", "bpql", 1, 9.0, held[:1], True, n=1, wall=1.0), frames=1000, error="diverged")]
    seeds = report_v2.per_seed(cut + alone)
    assert [(r["seed"], r["alone"], r["final_score"]) for r in seeds] == [(0, True, 500.0), (1, False, 9.0)]
    row = report_v2.cell_row("CartPole-v1", "bpql", cut + alone, 20)
    cols = [c.strip() for c in row.strip("|").split("|")]
    assert cols[3] == "1/2" and cols[9] == "-" and cols[-1] == "1"  # no full batch; seed 1's error counted once


# ------------------------------------------------------------------ one learner's divergence in a batch
def test_a_diverging_learner_stops_alone_and_the_others_run_as_without_it(monkeypatch):
    """Learner 1's output weights overflow its Q-values at the first frame: it stops there with its
    error; learners 0 and 2 train the whole budget, exactly as a batch of their seeds alone."""
    import torch

    from torchrl_rnql import batched

    real = batched.make_batched_learner

    def overflowing(algo, n_obs, n_act, seeds, **kw):
        learner = real(algo, n_obs, n_act, seeds, **kw)
        if 11 in seeds:
            with torch.no_grad():
                learner.net.beta.data[list(seeds).index(11)] = 3e38  # finite; its sums overflow
        return learner

    monkeypatch.setattr(batched, "make_batched_learner", overflowing)
    kw = dict(budget=200, eval_every=100, progress=False, protocol="v2")
    three = gym_runs.run_gym_batch("CartPole-v1", "bpql", [10, 11, 12], **kw)
    two = gym_runs.run_gym_batch("CartPole-v1", "bpql", [10, 12], **kw)
    assert three[1]["error"].startswith("frame 1: the Q-values of learners [1] became NaN or inf")
    assert three[1]["curve"] == [] and three[1]["frames"] == 0  # it never learned from a frame
    for a, b in zip([three[0], three[2]], two):
        assert a["error"] is None and a["frames"] == 200 and a["curve"] == b["curve"] and len(a["curve"]) == 2
        assert a["final_score"] == b["final_score"]


def test_a_robust_learner_whose_refit_diverges_stops_and_the_step_is_taken_without_it(monkeypatch):
    from torchrl_rnql import batched_robust
    from torchrl_rnql.errors import DivergenceError

    real = batched_robust.BatchedFittedQUpdater._refit
    calls = []

    def refit(self, i):
        if self.net.num_learners == 3 and i == 1:  # as the real one when beta is not finite: nothing written
            calls.append(i)
            raise DivergenceError(f"learner {i}'s refit produced a non-finite beta", learners=[i])
        return real(self, i)

    monkeypatch.setattr(batched_robust.BatchedFittedQUpdater, "_refit", refit)
    kw = dict(budget=300, eval_every=100, progress=False, protocol="v2")
    three = gym_runs.run_gym_batch("CartPole-v1", "rnql-robust", [10, 11, 12], **kw)
    two = gym_runs.run_gym_batch("CartPole-v1", "rnql-robust", [10, 12], **kw)
    assert calls == [1] and three[1]["error"].startswith("frame ") and "learner 1's refit" in three[1]["error"]
    assert three[1]["frames"] == int(three[1]["error"].split()[1].rstrip(":")) - 1 < 300
    for a, b in zip([three[0], three[2]], two):
        assert a["error"] is None and a["frames"] == 300 and a["curve"] == b["curve"] and len(a["curve"]) == 3
        assert a["final_score"] == b["final_score"]


def test_a_record_cut_short_by_another_learners_divergence_is_run_again():
    from torchrl_rnql.bench.records import cut_by_another

    batch = dict(seeds=[2000, 2001, 2002])
    base = dict(frames=900, budget=1000, batch=batch, error="the Q-values of learners [1] became NaN or inf")
    assert cut_by_another(dict(base, seed=2000)) and cut_by_another(dict(base, seed=2002))
    assert not cut_by_another(dict(base, seed=2001))  # its own divergence: done
    assert not cut_by_another(dict(base, seed=2000, frames=1000))  # trained its whole budget
    assert not cut_by_another(dict(base, seed=2000, error=None)) and not cut_by_another(dict(base, seed=2000, alone=True))
    assert not cut_by_another(dict(base, seed=2001, error="frame 12: the Q-values of learners [1] became NaN or inf"))


def test_the_rerun_of_a_cut_record_is_appended_beside_it(tmp_path):
    path = tmp_path / "r.jsonl"
    cut = v2_record("CartPole-v1", "bpql", 2000, curve=[(100, 20.0)], threshold=475.0, wall_s=1.0, budget=1000,
                    frames=900, alone=False, batch=dict(seeds=[2000, 2001], n=2, wall_s=1.0), options={},
                    error="the Q-values of learners [1] became NaN or inf", final_score=20.0)
    records.append_records(path, [cut])
    full = dict(cut, frames=1000, error=None, curve=[[100, 20.0], [1000, 30.0]])
    assert [r["frames"] for r in records.append_records(path, [full])] == [1000]  # the rerun counts
    assert [r["frames"] for r in records.append_records(path, [full])] == [1000]  # held now: not appended again
    assert len(path.read_text().splitlines()) == 2  # the cut record stays in the file
    # dropping another algorithm's records keeps both lines (the cut one is hidden from load_records, not gone)
    records.append_records(path, [dict(full, algo="dqn")])
    records.drop_records(path, ["dqn"])
    assert [(r["algo"], r["frames"]) for r in map(json.loads, path.read_text().splitlines())] == [
        ("bpql", 900), ("bpql", 1000)]
    records.drop_records(path, ["bpql"], protocol="v1")  # v2 records: a v1-only drop keeps them
    assert len(path.read_text().splitlines()) == 2


def test_every_record_carries_the_machine_speed_of_its_day():
    m = records.meta(["run"])
    assert m["command"] == "rnql-bench run" and 0 < m["speed_ref_s"] < 10
    assert records.speed_reference(repeats=1) > 0
