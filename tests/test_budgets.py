"""The tuning-budget table counts every tuning run on record, and only those."""
import json

from torchrl_rnql.bench import budgets


def _write(path, records):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def test_budgets_count_configurations_runs_and_seeds_from_the_records(tmp_path):
    res = tmp_path / "benchmarks" / "results"
    for config in ("default", "lr3e-4"):
        _write(res / "gym_tune" / f"CartPole-v1__dqn__{config}.jsonl",
               [dict(task="CartPole-v1", algo="dqn", seed=s) for s in (1000, 1001)])
    _write(res / "robust_tune_round1.jsonl", [dict(env="CartPole-v1", config="r1:robust", seed=1000)])
    _write(res / "stays_solved" / "base.jsonl", [dict(task="CartPole-v1", algo="rnql-robust", seed=s)
                                                 for s in range(1000, 1010)])
    _write(tmp_path / "docs" / "results" / "tuning_cells.jsonl",
           [dict(algo=a, point=dict(lr=0.1), seed=1000) for a in ("rnql-pa", "rnql", "dqn")])
    # a study's baseline copied from a first look counts once; the study's own configuration counts
    look = [dict(task="MountainCar-v0", algo="rnql-robust", seed=s, options={}) for s in range(1000, 1003)]
    _write(res / "stays_solved" / "mc.jsonl", look)
    _write(res / "acrobot_v2" / "base.jsonl", look)
    _write(res / "v2_first_look" / "alone.jsonl", [dict(task="MountainCar-v0", algo="dqn", seed=1000)])  # a look
    _write(res / "acrobot_v2" / "eps25k.jsonl", [dict(r, options={"eps_frames": 25000}) for r in look])
    cells = budgets.count(tmp_path)
    mc = cells[("MountainCar-v0", "rnql-robust")]
    assert (len(mc["configs"]), mc["runs"]) == (2, 6) and mc["sources"] == {"stays_solved/", "acrobot_v2/"}
    assert ("MountainCar-v0", "dqn") not in cells
    dqn = cells[("CartPole-v1", "dqn")]
    assert (len(dqn["configs"]), dqn["runs"], sorted(dqn["seeds"])) == (2, 4, [1000, 1001])
    robust = cells[("CartPole-v1", "rnql-robust")]
    assert (len(robust["configs"]), robust["runs"]) == (2, 11) and robust["objectives"] == {budgets.V1, budgets.V2}
    assert cells[("RNQL/Avoidance-v0", "rnql")]["runs"] == 2 and cells[("RNQL/Avoidance-v0", "dqn")]["runs"] == 1
    text = budgets.table(tmp_path, algos=("rnql-robust", "dqn", "sb3-dqn"), tasks=("CartPole-v1", "Acrobot-v1"))
    assert "| CartPole-v1 | dqn | 2 | 4 | 1000-1001 | v1: first solve | `gym_tune/` |" in text
    assert "| Acrobot-v1 | dqn | 0 | 0 | - | none | - |" in text
    assert "| CartPole-v1 | sb3-dqn | 0 | 0 | - | the zoo's settings, as published | - |" in text
