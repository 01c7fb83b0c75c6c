"""The L x N0 study of the two starts (torchrl_rnql.experiments.sensitivity; docs/experiments.md)."""
import dataclasses
import json

from torchrl_rnql.experiments import protocol as P
from torchrl_rnql.experiments import sensitivity as S
from torchrl_rnql.experiments.report.sensitivity import sensitivity_table

TINY = dataclasses.replace(P.QUICK, trials=1, avoidance_steps=300, success_steps=200, check_every=100)


def test_the_cells_cover_every_L_and_multiple_with_both_starts():
    cells = S.cells()
    assert len(cells) == len(S.HIDDEN) * len(S.MULTIPLES) * 2
    assert ("original", 10, 5) in cells and ("lsqi", 100, 500) in cells
    assert S.cells([3], [0.1]) == [("lsqi", 3, 1), ("original", 3, 1)]  # N0 at least 1


def test_a_tiny_study_runs_both_starts_records_each_trial_and_resumes(tmp_path):
    path = tmp_path / "sens.jsonl"
    records = S.run_sensitivity(path, out=tmp_path / "m", seeds=[0, 1], workers=1, hidden=[6], multiples=[0.5],
                                proto=TINY, progress=False, log=lambda _: None)
    assert [(r["init"], r["num_hidden"], r["init_samples"], r["seed"]) for r in records] == [
        ("lsqi", 6, 3, 0), ("lsqi", 6, 3, 1), ("original", 6, 3, 0), ("original", 6, 3, 1)]
    assert all(set(r) == {"init", "num_hidden", "init_samples", "seed", "converged", "train_steps", "failure",
                          "collisions"} for r in records)
    assert all(r["failure"] == "" and r["train_steps"] > 0 for r in records)  # N0 < L starts by the pseudo-inverse
    lines = path.read_text()
    again = S.run_sensitivity(path, out=tmp_path / "m", seeds=[0, 1], workers=1, hidden=[6], multiples=[0.5],
                              proto=TINY, progress=False, log=lambda _: None)
    assert again == records and path.read_text() == lines  # nothing ran again
    table = sensitivity_table([json.loads(x) for x in lines.splitlines()], "cmd")
    assert "| 6 | LSQI " in table and "Produced by `cmd`" in table
