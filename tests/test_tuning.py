"""Equal tuning budgets (torchrl_rnql.experiments.tuning): the grids, the score, the choice, and how
the protocol applies it (docs/experiments.md, "Tuning")."""
import json
import math

import pytest

from torchrl_rnql.experiments import protocol as P
from torchrl_rnql.experiments import tuning as T
from torchrl_rnql.defaults import learner_defaults


def test_every_algorithm_gets_the_same_budget_on_seeds_it_does_not_report():
    assert {T._grid_size(space) for space in T.SPACES.values()} == {T.BUDGET_CONFIGS}
    assert not set(T.TUNING_SEEDS) & set(range(P.Protocol().trials))
    with pytest.raises(ValueError, match="are reported seeds"):
        T.tune(["bpql"], seeds=[3, 1000], path="unused.json")
    with pytest.raises(ValueError, match="no search space"):
        T.tune(["sarsa"])
    for algo in P.ALGORITHMS:  # every algorithm is tuned itself or through the one it varies, or says why not
        assert (T.TUNED_FROM.get(algo, algo) in T.SPACES) != (algo in T.UNTUNED)
    assert T.tuned_overrides("rnql-robust") == {}


def _cell(point, seed, converged, steps, outcomes):
    return {"config": {**point, "seed": seed}, "converged": converged, "train_steps": steps,
            "tests": {f"nav_{i}": {"outcome": o, "steps": 1} for i, o in enumerate(outcomes, 1)}}


def test_the_score_counts_full_successes_then_fewer_steps_then_grid_order():
    space = {"lr": [0.1, 0.3], "num_hidden": [20]}
    a, b = {"lr": 0.1, "num_hidden": 20}, {"lr": 0.3, "num_hidden": 20}
    ok, stall = ["reached"] * 4, ["reached", "stall", "reached", "reached"]
    records = [_cell(a, 0, True, 500, ok), _cell(a, 1, True, 900, stall),  # a stall is no success
               _cell(b, 0, True, 2000, ok), _cell(b, 1, False, 15000, ok)]
    rows = T.score_points(records, space, cap=15000)
    assert [(r["config"], r["success"], r["of"], r["converged"]) for r in rows] == [(a, 1, 2, 2), (b, 1, 2, 1)]
    assert rows[1]["mean_train_steps"] == (2000 + 15000) / 2
    assert T.choose(rows)["config"] == a  # tied on success: fewer mean steps wins
    tie = [dict(rows[0], mean_train_steps=1.0), dict(rows[1], mean_train_steps=1.0)]
    assert T.choose(tie)["config"] == a  # then the earlier grid point
    assert math.isnan(T.score_points([], space, cap=1)[0]["mean_train_steps"])


def test_the_protocol_applies_the_choice_and_the_variants_inherit_it(tmp_path):
    path = tmp_path / "tuning.json"
    assert T.load_tuning(path) is None and T.tuned_overrides("bpql", path) == {}
    path.write_text(json.dumps({"algos": {"rnql-pa": {"chosen": {"num_hidden": 20, "alpha": 0.3}}}}))
    assert T.tuned_overrides("rnql-pa-original", path) == {"num_hidden": 20, "alpha": 0.3}
    assert T.tuned_overrides("bpql", path) == {}
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a tuning record"):
        T.load_tuning(path)


def test_train_config_layers_defaults_tuning_and_the_algorithm_s_own_options():
    proto = P.Protocol()
    untuned = P._train_config("avoidance", "dqn", 0, proto, tuned=False)
    assert untuned.lr == learner_defaults("dqn")["lr"] and untuned.num_hidden == proto.num_hidden
    chosen = T.tuned_overrides("rnql-pa")
    cfg = P._train_config("avoidance", "rnql-pa-original", 0, proto)
    assert cfg.init == "original" and cfg.covariance == "per_action"  # the variant's own options win
    assert all(getattr(cfg, k) == v for k, v in chosen.items())  # the rest is rnql-pa's tuned choice
    assert P._train_config("avoidance", "rnql-pa-noforward", 0, proto).forward_reward == 0.0


def test_compact_cells_keep_the_point_the_seed_and_every_ending():
    space = {"lr": [0.1], "num_hidden": [20]}
    rec = _cell({"lr": 0.1, "num_hidden": 20, "gamma": 0.9}, 1000, False, 15000, ["collision", "stall"])
    c = T.compact_cell("bpql", rec, space)
    assert c == {"algo": "bpql", "seed": 1000, "point": {"lr": 0.1, "num_hidden": 20}, "converged": False,
                 "train_steps": 15000, "tests": {"nav_1": "collision", "nav_2": "stall"}, "error": ""}
