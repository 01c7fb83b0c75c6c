"""rnql-sweep: cells from a grid, results streamed to jsonl, resume without rerunning, Ray and local backends."""
import json

import pytest

from torchrl_rnql.experiments.cli import sweep_main
from torchrl_rnql.experiments.config import ConfigError
from torchrl_rnql.experiments.sweep import SweepSpec, make_cells, plot_success, read_results, run_sweep, success_table

BASE = dict(max_train_steps=400, num_hidden=16, init_samples=30, check_every=200, success_steps=200)


def test_cells_are_the_grid_times_the_seeds_and_are_validated():
    cells = make_cells(SweepSpec(grid={"alpha": [0.3, 1.0], "num_hidden": [10, 20]}, seeds=[1000, 1001], base=BASE))
    assert len(cells) == 8 and len({c["key"] for c in cells}) == 8
    assert {c["config"]["seed"] for c in cells} == {1000, 1001}
    with pytest.raises(ConfigError, match="num_hidden: expected an int"):
        make_cells(SweepSpec(grid={"num_hidden": ["ten"]}, seeds=[0]))
    with pytest.raises(ConfigError, match="seed: give the seeds"):
        make_cells(SweepSpec(grid={"seed": [1, 2]}, seeds=[0]))
    with pytest.raises(ConfigError, match="grid.alpha: expected a non-empty list"):
        make_cells(SweepSpec(grid={"alpha": []}, seeds=[0]))


def test_units_are_the_seeds_of_a_grid_point_trained_as_one_batch(tmp_path):
    from torchrl_rnql.experiments.sweep import make_units, run_cells

    cells = make_cells(SweepSpec(grid={"alpha": [0.3, 3.0]}, seeds=[1000, 1001, 1002], base=BASE))
    units = make_units(cells)
    assert [len(u) for u in units] == [3, 3]
    assert all(len({c["config"]["alpha"] for c in u}) == 1 for u in units)
    assert [len(u) for u in make_units(cells, 2)] == [2, 1, 2, 1]
    batch = run_cells(units[0], str(tmp_path))
    alone = run_cells([units[0][1]], str(tmp_path / "alone"))
    assert [r["key"] for r in batch] == [c["key"] for c in units[0]]
    assert (batch[1]["train_steps"], batch[1]["tests"]) == (alone[0]["train_steps"], alone[0]["tests"])


def test_local_sweep_streams_results_and_resumes_without_rerunning(tmp_path, monkeypatch):
    spec = SweepSpec(grid={"alpha": [0.3, 3.0]}, seeds=[1000], base=BASE)
    records = run_sweep(spec, tmp_path, backend="local", workers=2, progress=False, log=lambda *_: None)
    assert len(records) == 2 and {r["config"]["alpha"] for r in records} == {0.3, 3.0}
    for r in records:
        assert set(r["tests"]) == {"nav_1", "nav_2", "nav_3", "nav_4"}
        assert all(t["outcome"] in ("reached", "collision", "stall") for t in r["tests"].values())
    # a killed sweep leaves a torn last line; the next run drops it and runs only the missing cells
    path = tmp_path / "results.jsonl"
    path.write_text(path.read_text() + '{"key": "torn')
    ran = []
    import torchrl_rnql.experiments.sweep as sweep

    real = sweep.run_cells
    monkeypatch.setattr(sweep, "_execute", lambda units, root, *a: (ran.extend(units) or [real(u, root) for u in units]))
    bigger = SweepSpec(grid={"alpha": [0.3, 3.0]}, seeds=[1000, 1001], base=BASE)
    again = run_sweep(bigger, tmp_path, backend="local", progress=False, log=lambda *_: None, resume=True)
    assert len(again) == 4 and sum(map(len, ran)) == 2 and all(c["config"]["seed"] == 1001 for u in ran for c in u)
    assert len(read_results(path)) == 4
    table = success_table(again, "alpha")
    assert "| 0.3 | 2 |" in table and "| 3.0 | 2 |" in table
    assert plot_success(again, "alpha", tmp_path / "a.png").stat().st_size > 5_000


@pytest.mark.integration
def test_sweep_on_a_local_ray_with_2_cpus(tmp_path, capsys):
    pytest.importorskip("ray")
    code = sweep_main(["--grid", "{alpha: [0.3, 3.0]}", "--seeds", "[1000]", "--workers", "2", "--learners_per_unit", "1",
                       "--base", json.dumps(BASE), "--out", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "| alpha | cells |" in out and (tmp_path / "success_alpha.png").is_file()
    assert len(read_results(tmp_path / "results.jsonl")) == 2


@pytest.mark.parametrize("argv, message", [
    (["--grid", "{alpah: [1]}"], "unknown option(s) ['alpah']"),
    (["--grid", "{}"], "--grid: name at least one option"),
    (["--grid", "{alpha: [1.0]}", "--backend", "slurm"], "--backend: expected ray or local"),
    (["--grid", "{alpha: [1.0]}", "--plot", "[gamma]"], "--plot: ['gamma'] are not options of the grid"),
])
def test_sweep_user_errors_are_one_line(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        sweep_main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
