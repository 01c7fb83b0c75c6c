"""The results page from records (synthetic ones, fast): tables, verdicts, provenance, byte-exact re-render."""
import copy
import json
import math
import pathlib

import pytest

from torchrl_rnql.experiments import protocol as P
from torchrl_rnql.experiments.report import tables
from torchrl_rnql.experiments.report.curves import curve_grid
from torchrl_rnql.experiments.report.figures import plan_figures
from torchrl_rnql.experiments.report.page import environment_record
from torchrl_rnql.experiments.report.records import compact_trial, git_state, read_records, run_record, write_records
from torchrl_rnql.experiments.report.sensitivity import sensitivity_table
from torchrl_rnql.experiments.report.verdicts import verdicts
from torchrl_rnql.experiments.reproduction import render_from_records, reproduce

REPO = pathlib.Path(__file__).resolve().parents[1]
CAP = 50_000
ENV = dict(python="3", torch="t", torchrl="r", tensordict="d", gymnasium="g", pymunk="p", numpy="n", cpu="cpu", cores=2)
TUNING = {"seeds": [1000, 1001], "budget": {"configs": 24, "seeds": 5}, "score": "the share of tuning seeds that converged",
          "algos": {"rnql-pa": {"space": {"num_hidden": [20, 50], "alpha": [0.5, 1.0]}, "chosen": {"num_hidden": 50},
                                "chosen_score": 0.6, "configs_tried": 24}}}


# ------------------------------------------------------------------------------ synthetic records
def _avoidance(algo, seed, *, converged=True, steps=1000, time_s=1.0, at_cap=True, failure=""):
    tests = {f"{w}/{s}": dict(steps=CAP if at_cap else 1234, collision=not at_cap, stalled=False)
             for w in P.AVOIDANCE_TEST_WORLDS for s in P.NAV_STARTS}
    return dict(kind="avoidance", algo=algo, seed=seed, converged=converged and not failure,
                init_failed=failure == "init", failure=failure, train_steps=0 if failure else steps,
                train_time_s=math.nan if failure else time_s, checkpoint="" if failure else "x",
                tests={} if failure else tests, learning_curve=[] if failure else [[250, 10], [steps, CAP]])


def _goal(algo, seed, *, converged=True, steps=500, time_s=2.0, moving=100, reached=True):
    tests = {s: dict(steps=moving, reached=reached, collision=False, stalled=False) for s in ["train", *P.GOAL_TEST_STARTS]}
    return dict(kind="goal_seeking", algo=algo, seed=seed, converged=converged, init_failed=False, failure="",
                train_steps=steps, train_time_s=time_s, checkpoint="x", tests=tests,
                learning_curve=[[250, 1000], [steps, moving]])


def _nav(algo, seed, world, goal, start, reached=True, collision=False):
    return dict(algo=algo, seed=seed, world=world, goal=goal or "goal", start=start, reached=reached,
                collision=collision, stalled=not (reached or collision), steps=100 if reached or collision else 2000)


def paper_like():
    """Three seeds in which every one of the paper's claims holds."""
    results = []
    for seed in range(3):
        results += [_avoidance("rnql", seed, steps=250 * (seed + 1)), _avoidance("rnql-pa", seed, steps=300),
                    _avoidance("rnql-pa-original", seed, steps=2000, time_s=3.0),
                    _avoidance("bpql", seed, steps=5000, time_s=9.0, at_cap=False)]
        results += [_goal("rnql", seed, steps=400, moving=90), _goal("rnql-pa", seed, steps=400, moving=80),
                    _goal("bpql", seed, steps=900, time_s=5.0, moving=150)]
    nav = [_nav(a, s, w, g, st, reached=a != "bpql" or w == "simple")
           for a in P.NAV_ALGOS for s in range(3) for w, g in P.NAV_CASES for st in P.NAV_STARTS]
    return results, nav


def row(table: str, label: str) -> list[str]:
    (line,) = [ln for ln in table.splitlines() if ln.startswith(f"| {label} |")]
    return [c.strip() for c in line.strip("|").split("|")]


def records_folder(tmp_path, *, quick=False, tuning=None, results=None, nav=None):
    """A docs-like folder: <tmp>/docs/results/ with the records of a synthetic 3-seed run; the page path."""
    res, nav_rows = paper_like()
    run = run_record(P.Protocol(trials=3, tuned=False), quick=quick, command="rnql-reproduce --trials 3", wall_s=90.0,
                     commit="f" * 40, dirty=True, environment=ENV, tuning=tuning)
    page = tmp_path / "docs" / "results.md"
    write_records(page.with_suffix(""), run, res if results is None else results, nav_rows if nav is None else nav)
    return page


# ------------------------------------------------------------------------------------------ tables
def test_training_table_counts_converged_trials_and_failures():
    results, _ = paper_like()
    results[0]["converged"] = False  # rnql seed 0 (250 steps) did not converge: left out of the means
    results = [r for r in results if not (r["algo"] == "rnql-pa-original" and r["seed"] == 2)]
    results += [_avoidance("rnql-pa-original", 2, failure="init"), _avoidance("rnql-pa-original", 3, failure="numerical")]
    table = tables.training_table(results, "avoidance", P.AVOIDANCE_ALGOS)
    rnql = row(table, P.ALGORITHMS["rnql"][1])
    # the closest trial: a tie goes to the lower seed; the last two: every trial, the non-converged
    # one at the steps and time it ran
    assert rnql[1:] == ["2/3", "625 ± 177", "1: 500", "1.00 ± 0.00", "1: 1.00", "500", "1.00"]
    original = row(table, P.ALGORITHMS["rnql-pa-original"][1])
    assert original[1] == "2/4 (1 could not initialise; 1 lost P's positive definiteness)"
    assert original[6] == "2,000"  # failed trials did not start: not in the every-trial mean
    assert len(table.splitlines()) == 2 + 4
    assert len(tables.training_table(results, "goal_seeking", ["rnql", "rnql-pa-original"]).splitlines()) == 3


def test_test_tables_count_how_each_run_ended():
    results, nav = paper_like()
    results[3]["tests"]["maze/nav_2"] = dict(steps=CAP, collision=False, stalled=False)  # one BPQL run at the cap
    results[3]["tests"]["maze/nav_3"] = dict(steps=400, collision=False, stalled=True)  # one stalls
    moving = tables.moving_time_table(results, ["rnql", "bpql"], CAP)
    assert row(moving, "BPQL")[1:] == ["1,234; 0 / 12 / 0 of 12", "1,234; 0 / 12 / 0 of 12", "5,228; 1 / 10 / 1 of 12"]  # (10 x 1,234 + 50,000 + 400) / 12
    assert row(moving, P.ALGORITHMS["rnql"][1])[1] == "50,000; 12 / 0 / 0 of 12"
    assert "at cap / collision / stall" not in moving and "cap / collision / stall of runs" in moving

    results[-1]["tests"]["test_2"] = dict(steps=10, reached=False, collision=True, stalled=False)
    results[-2]["tests"]["test_2"] = dict(steps=1000, reached=False, collision=False, stalled=False)
    goal = tables.goal_steps_table(results, P.GOAL_ALGOS, 1000)
    assert row(goal, "BPQL")[1:] == ["150; 3 / 0 / 0 / 0 of 3"] * 2 + ["150; 2 / 1 / 0 / 0 of 3"] + ["150; 3 / 0 / 0 / 0 of 3"] * 2
    assert row(goal, P.ALGORITHMS["rnql-pa"][1])[3] == "80; 2 / 0 / 0 / 1 of 3"  # ran to the cap

    nav[0] = dict(nav[0], reached=False, collision=True)  # rnql-pa seed 0, simple, nav_1
    table = tables.navigation_table(nav, 2000)
    assert row(table, P.ALGORITHMS["rnql-pa"][1])[1:] == ["11 / 1 / 0 / 0 of 12"] + ["12 / 0 / 0 / 0 of 12"] * 3
    assert row(table, "BPQL")[1:] == ["12 / 0 / 0 / 0 of 12"] + ["0 / 0 / 12 / 0 of 12"] * 3
    per_start = tables.navigation_start_table(nav, "rnql-pa", 2000)
    assert row(per_start, "simple (goal)")[1:] == ["2 / 1 / 0 / 0 of 3"] + ["3 / 0 / 0 / 0 of 3"] * 3


def test_records_without_the_new_keys_still_render():
    """Records written before ``stalled``, ``collision`` (goal) and ``learning_curve`` existed: a missing key is False."""
    results, nav = paper_like()
    for r in results:
        r.pop("learning_curve")
        for t in r["tests"].values():
            t.pop("stalled")
            t.pop("collision", None) if r["kind"] == "goal_seeking" else None
    for n in nav:
        n.pop("stalled")
    results[3]["tests"]["simple/nav_1"] = dict(steps=700, collision=False)  # an old stall: neither cap nor collision
    moving = tables.moving_time_table(results, ["bpql"], CAP)
    assert row(moving, "BPQL")[1] == "1,190; 0 / 11 / 0 of 12, 1 other"  # (11 x 1,234 + 700) / 12
    assert row(tables.navigation_table(nav, 2000), "BPQL")[2] == "0 / 0 / 0 / 12 of 12"
    assert "learning_curves.png" not in [f["name"] for f in plan_figures(results, nav)]


def test_tables_take_whatever_algorithms_the_records_hold():
    results, nav = paper_like()
    results += [dict(r, algo="dqn") for r in results if r["algo"] == "bpql"]
    nav += [dict(n, algo="dqn") for n in nav if n["algo"] == "bpql"]
    assert tables.algos_in(results, "goal_seeking") == ["rnql", "rnql-pa", "bpql", "dqn"]
    assert row(tables.training_table(results, "avoidance", ["dqn"]), tables.label("dqn"))[1] == "3/3"
    assert len(tables.navigation_table(nav, 2000).splitlines()) == 2 + 4


def test_sensitivity_table_is_l_by_n0():
    recs = [dict(init=i, num_hidden=L, init_samples=int(L * q), seed=s, converged=i == "lsqi" or s == 0, train_steps=1,
                 failure="init" if i == "original" and s == 1 else "")
            for i in ("lsqi", "original") for L in (10, 20, 50, 100) for q in (0.5, 1, 2, 5) for s in range(4)]
    text = sensitivity_table(recs, "python scripts/sensitivity.py --seeds 4")
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    assert lines[0] == "| L | N0 = L/2 | N0 = 1 L | N0 = 2 L | N0 = 5 L |"
    assert [ln.split("|")[1].strip() for ln in lines[2:]] == ["10", "20", "50", "100"]
    assert row("\n".join(lines), "50")[1] == "LSQI 4/4 vs original 1/4 (1 i)"
    assert "Produced by `python scripts/sensitivity.py --seeds 4`." in text
    assert "was not recorded" in sensitivity_table(recs[:1])


def test_learning_curves_carry_a_converged_trial_forward():
    steps, values = curve_grid([[[250, 10], [500, 50]], [[250, 5], [500, 6], [750, 7]]])
    assert steps.tolist() == [250, 500, 750]
    assert values.tolist() == [[10, 50, 50], [5, 6, 7]]


# ---------------------------------------------------------------------------------------- verdicts
def test_every_claim_is_confirmed_on_paper_like_records():
    results, nav = paper_like()
    v = verdicts(results, nav, CAP)
    assert {k for k, (ok, _) in v.items() if not ok} == set()
    assert len(v) == 14
    assert v["generalisation_rnql"][1] == "every test run: complex: 12/12 runs at 50,000; maze: 12/12 runs at 50,000"
    assert v["avoidance_time_rnql"][1] == ("over every trial that started, a non-converged one counted at the cap "
                                           "(3 vs 3 trials; converged 3/3 vs 3/3): 1.00 s vs 9.00 s")


@pytest.mark.parametrize("change, flipped", [
    (lambda rs, nav: [r.update(train_steps=100, train_time_s=0.1) for r in rs if r["kind"] == "avoidance"
                      and r["algo"] == "bpql"], {"avoidance_steps_rnql", "avoidance_steps_rnql-pa",
                                                 "avoidance_time_rnql", "avoidance_time_rnql-pa"}),
    (lambda rs, nav: rs[0]["tests"]["maze/nav_3"].update(steps=49_999), {"generalisation_rnql"}),
    (lambda rs, nav: rs[0]["tests"]["maze/nav_3"].update(stalled=True), {"generalisation_rnql"}),
    (lambda rs, nav: [r.update(train_steps=10) for r in rs if r["algo"] == "rnql-pa-original"], {"lsqi_faster"}),
    # the original start slower in steps but faster in time: the claim (steps and time) falls
    (lambda rs, nav: [r.update(train_time_s=0.01) for r in rs if r["algo"] == "rnql-pa-original"], {"lsqi_faster"}),
    (lambda rs, nav: [r["tests"]["test_3"].update(steps=500) for r in rs if r["algo"] == "rnql-pa"
                      and r["kind"] == "goal_seeking"], {"goal_moving_rnql-pa"}),
    (lambda rs, nav: nav[5].update(reached=False), {"nav_all_rnql-pa"}),
    (lambda rs, nav: [r.update(reached=True) for r in nav if r["algo"] == "bpql"], {"nav_bpql_simple_only"}),
    (lambda rs, nav: [r.update(reached=False) for r in nav if r["algo"] == "bpql"], {"nav_bpql_simple_only"}),
])
def test_a_verdict_flips_when_the_records_change(change, flipped):
    results, nav = copy.deepcopy(paper_like())
    change(results, nav)
    assert {k for k, (ok, _) in verdicts(results, nav, CAP).items() if not ok} == flipped


def test_training_verdicts_count_every_trial_for_steps_and_time_alike():
    results, nav = paper_like()
    # RNQL (shared P) converges faster when it converges, but rarely: over every trial it is slower
    for r in results:
        if r["kind"] == "goal_seeking" and r["algo"] == "rnql":
            r.update(converged=r["seed"] == 0, train_steps=100 if r["seed"] == 0 else 5000,
                     train_time_s=0.1 if r["seed"] == 0 else 9.0)
    v = verdicts(results, nav, CAP)
    assert not v["goal_steps_rnql"][0] and v["goal_steps_rnql-pa"][0]
    assert v["goal_steps_rnql"][1].endswith("converged 1/3 vs 3/3): 3,367 steps vs 900 steps; 6.03 s vs 5.00 s")


def test_a_claim_without_its_algorithms_is_left_out():
    results, nav = paper_like()
    v = verdicts([r for r in results if r["algo"] != "bpql"], [n for n in nav if n["algo"] != "bpql"], CAP)
    assert set(v) == {"generalisation_rnql", "generalisation_rnql-pa", "lsqi_faster", "nav_all_rnql", "nav_all_rnql-pa"}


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


def test_the_page_is_rendered_from_its_records_and_re_renders_byte_for_byte(tmp_path):
    page = records_folder(tmp_path, tuning=TUNING)
    text = render_from_records(page)
    assert text.startswith("# Results") and "Smoke run" not in text
    assert f"commit `{'f' * 40}` (dirty tree" in text and "Produced by `rnql-reproduce --trials 3` in 1.5 minutes" in text
    for table in _tables(text):
        assert len({ln.count("|") for ln in table}) == 1, table  # every row has the header's columns
        assert set(table[1].replace("|", "")) == {"-"}
    assert text.count("**confirmed**") == 14 and "**not confirmed**" not in text
    # the protocol is the units' configurations, not typed: shared settings, then those that differ
    assert "- `num_hidden` = `50`: L, the number of hidden nodes" in text
    assert "- `gamma` = `0.9`" in text and "`temperature_decay` = `0.999`" in text
    varying = [t for t in _tables(text) if "`covariance`" in t[0]][0]
    assert len(varying) == 2 + len(P.UNITS) and "`max_train_steps`" in varying[0] and "`seed`" not in varying[0]
    assert "`forward_reward` = `0.1`" in text and "net displacement over the last 100 steps is under 20.0" in text
    assert "## Tuning" in text and "24 configurations x 5 seeds" in text and "1000, 1001 (none of them a seed" in text and "`alpha` in `[0.5, 1.0]`" in text
    assert "| RNQL (per-action P) | `alpha` in `[0.5, 1.0]`; `num_hidden` in `[20, 50]` | 24 | `num_hidden` = `50` | 0.6 |" in text
    for fig in range(5, 18):
        assert f"Fig. {fig} (paper) — " in text
    assert "![Learning curves (not in the paper)" in text and "](figures/learning_curves.png)" in text
    assert "spec" not in text and "## Sensitivity" not in text

    folder = page.with_suffix("")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    lines = []
    assert reproduce(from_trials=True, out=folder, page=page, log=lines.append) == page
    assert page.read_text() == text
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # the records are not rewritten
    assert any(line.startswith("not drawn: fig05_avoidance_rnql.png (no module for avoidance/rnql") for line in lines)
    assert sorted(p.name for p in (page.parent / "figures").iterdir()) == ["learning_curves.png"]
    curves = (page.parent / "figures" / "learning_curves.png").read_bytes()
    # elsewhere, from the same records: the same page, the same records, the same figure, bytes alike
    other = tmp_path / "site" / "results.md"
    reproduce(from_trials=True, out=folder, page=other, log=lines.append)
    assert other.read_bytes() == page.read_bytes()
    assert {p.name: p.read_bytes() for p in other.with_suffix("").iterdir()} == before
    assert (other.parent / "figures" / "learning_curves.png").read_bytes() == curves


def test_a_quick_page_says_so_and_judges_nothing(tmp_path):
    text = render_from_records(records_folder(tmp_path, quick=True))
    assert text.startswith("> **Smoke run (`--quick`)**")
    assert "confirmed**" not in text and text.count("- A smoke run: no claim is judged.") == 6


def test_the_page_shows_the_sensitivity_study_and_a_tuning_file(tmp_path):
    page = records_folder(tmp_path)
    folder = page.with_suffix("")
    recs = [dict(init=i, num_hidden=10, init_samples=n, seed=0, converged=True, train_steps=1, failure="")
            for i in ("lsqi", "original") for n in (5, 10)]
    (folder / "sensitivity.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    (folder / "sensitivity.json").write_text(json.dumps({"command": "python scripts/sensitivity.py"}))
    assert "## Tuning" not in render_from_records(page)
    (folder / "tuning.json").write_text(json.dumps(TUNING))  # used where run.json has no tuning record
    text = render_from_records(page)
    assert "## Tuning" in text and "## Sensitivity of the two starts to L and N0" in text
    assert "Produced by `python scripts/sensitivity.py`." in text and "| 10 | LSQI 1/1 vs original 1/1 |" in text


def test_records_round_trip_to_the_same_bytes(tmp_path):
    page = records_folder(tmp_path)
    rec = read_records(page.with_suffix(""))
    assert all(r["init_failed"] == (r["failure"] == "init") for r in rec.trials)
    write_records(tmp_path / "again", rec.run, rec.trials, rec.navigation)
    for name in ("run.json", "trials.jsonl", "navigation.json"):
        assert (tmp_path / "again" / name).read_bytes() == (page.with_suffix("") / name).read_bytes()
    assert "init_failed" not in compact_trial(_avoidance("rnql", 0, failure="init"))
    assert compact_trial(_avoidance("rnql", 0, failure="init"))["train_time_s"] is None  # NaN: null in the records
    with pytest.raises(FileNotFoundError, match="missing run.json, trials.jsonl, navigation.json"):
        read_records(tmp_path / "none")


def test_run_record_holds_every_units_exact_configuration():
    proto = P.Protocol(trials=2)
    run = run_record(proto, quick=False, command="c", wall_s=1.0, commit="x", dirty=False, environment=ENV, tuning=None)
    assert [(u["kind"], u["algo"]) for u in run["units"]] == P.UNITS
    for u in run["units"]:
        cfg = vars(P._train_config(u["kind"], u["algo"], 1, proto)).copy()
        del cfg["seed"]
        assert u["config"] == cfg and u["seeds"] == [0, 1] and "configs_by_seed" not in u
    assert run["protocol"] == vars(proto) and run["tuning"] is None
    assert run["rules"]["tasks"]["avoidance"]["stall_rule"] and run["rules"]["tasks"]["goal_seeking"]["stall_rule"]
    json.dumps(run, allow_nan=False)


def test_git_state_outside_and_inside_a_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert git_state() == ("unknown", False)
    assert {"python", "torch", "cpu", "cores"} <= set(environment_record())
    if (REPO / ".git").exists():
        commit, dirty = git_state(REPO)
        assert len(commit) == 40 and isinstance(dirty, bool)


def test_the_committed_results_page_re_renders_from_its_records():
    """docs/results.md is what its committed records (docs/results/) render to, byte for byte."""
    page = REPO / "docs" / "results.md"
    if not (REPO / "docs" / "results" / "run.json").is_file():
        pytest.skip("docs/results/run.json is not committed yet: the page predates its records "
                    "(regenerate with rnql-reproduce --page docs/results.md)")
    assert render_from_records(page) == page.read_text(), (
        "docs/results.md differs from what docs/results/ renders to: re-render it with "
        "rnql-reproduce --from_trials --out docs/results --page docs/results.md")


def test_the_committed_readme_summary_is_what_the_records_render_to():
    """README.md's results summary is generated from the committed records (rnql-reproduce --readme)."""
    from torchrl_rnql.experiments.report.records import read_records
    from torchrl_rnql.experiments.report.summary import readme_block

    if not (REPO / "docs" / "results" / "run.json").is_file():
        pytest.skip("docs/results/run.json is not committed yet (regenerate with rnql-reproduce --readme README.md)")
    assert readme_block(read_records(REPO / "docs" / "results")) in (REPO / "README.md").read_text(), (
        "README.md's results summary differs from the committed records: re-render it with "
        "rnql-reproduce --from_trials --out docs/results --page docs/results.md --readme README.md")


def test_update_readme_rewrites_only_its_block_and_refuses_a_readme_without_one(tmp_path):
    from torchrl_rnql.experiments.report.records import read_records
    from torchrl_rnql.experiments.report.summary import BEGIN, END, readme_summary, update_readme

    rec = read_records(records_folder(tmp_path).with_suffix(""))
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{BEGIN}\nold\n{END}\nafter\n")
    text = update_readme(readme, rec)
    summary = readme_summary(rec)
    assert text == readme.read_text() == f"# title\n\nbefore\n{BEGIN}\n{summary}\n{END}\nafter\n"
    assert "converged in" in summary and ("confirmed" in summary) and "old" not in text
    readme.write_text("no block here\n")
    with pytest.raises(ValueError, match="expected one results-summary block"):
        update_readme(readme, rec)
    assert readme.read_text() == "no block here\n"  # a refused call changes nothing
    quick = read_records(records_folder(tmp_path / "q", quick=True).with_suffix(""))
    assert readme_summary(quick).startswith("A smoke run") and "confirmed" not in readme_summary(quick)
