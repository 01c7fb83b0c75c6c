"""The reactive baselines (torchrl_rnql.bench.reactive) and their tuning (torchrl_rnql.bench.reactive_tuning)."""
import math
import pathlib

import gymnasium as gym
import numpy as np
import pytest

import rnql_envs
from rnql_envs.obstacles import Segment
from torchrl_rnql.bench import reactive_tuning
from torchrl_rnql.bench.reactive import DEFAULTS, BugFollower, PotentialField, ReactiveError, make_controller
from torchrl_rnql.evaluation import greedy_rollout

NAMES = ("potential_field", "bug")
ROOT = pathlib.Path(__file__).resolve().parents[1]
# a 150-unit wall across the straight line from the start to the goal
WALL = rnql_envs.World(name="wall", width=270.0, height=350.0, obstacles=(Segment((60.0, 175.0), (210.0, 175.0), 2.0),))
FACING_WALL, BEHIND_WALL = (135.0, 120.0, math.pi / 2), (135.0, 260.0)


def _env(world="open", start="train", goal="goal"):
    return gym.make("RNQL/Navigation-v0", world=world, start=start, goal=goal).unwrapped


@pytest.mark.parametrize("name", NAMES)
def test_reaches_the_goal_in_the_open_world_from_a_start_facing_away(name):
    start = (49.0, 52.0, math.atan2(290 - 52, 190 - 49) + math.pi)  # the goal (190, 290) straight behind
    env = _env(start=start)
    obs, _ = env.reset()
    assert abs(obs[-2]) > 0.99  # theta_e / pi: the goal is behind
    assert reactive_tuning.run_controller(name, DEFAULTS[name], "open", start, "goal")["outcome"] == "reached"


@pytest.mark.parametrize("name", NAMES)
def test_goes_around_a_wall_straight_ahead(name):
    # heading straight for the goal (no ranges read) hits the wall: the wall is in the way
    env = _env(WALL, FACING_WALL, BEHIND_WALL)
    naive = greedy_rollout(env, lambda obs: int(np.argmin(np.abs(np.radians(env.actions_deg) - obs[-2] * math.pi))), max_steps=500)
    assert naive.outcome == "collision"
    run = reactive_tuning.run_controller(name, DEFAULTS[name], WALL, FACING_WALL, BEHIND_WALL)
    assert run["outcome"] == "reached", run


@pytest.mark.parametrize("name", NAMES)
def test_policies_are_deterministic_and_reset_clears_the_memory(name):
    from torchrl_rnql.bench.worlds import generate

    world = generate("maze", 3).world  # a tuning world

    def actions(policy):
        env = _env(world, "start_1", "goal")
        taken = []
        policy.reset()
        greedy_rollout(env, lambda obs: taken.append(policy(obs)) or taken[-1], max_steps=300)
        return taken

    policy = make_controller(name, _env(world, "start_1", "goal"), **DEFAULTS[name])
    first = actions(policy)
    assert len(set(first)) > 1  # it turned: a constant policy would pass trivially
    assert actions(policy) == first  # the same object after reset()
    assert actions(make_controller(name, _env(world, "start_1", "goal"))) == first  # a fresh one, defaults


def test_the_bug_follower_remembers_the_hit():
    env = _env(WALL, FACING_WALL, BEHIND_WALL)
    bug = BugFollower.for_env(env)
    obs, _ = env.reset()
    for _ in range(40):
        obs, *_ = env.step(bug(obs))
    assert bug.following in (1, -1) and math.isfinite(bug.d_min)
    bug.reset()
    assert bug.following == 0 and bug.d_min == math.inf


@pytest.mark.parametrize("cls, bad, name", [
    (PotentialField, {"repulsion": -1.0}, "repulsion"),
    (PotentialField, {"repulsion": float("nan")}, "repulsion"),
    (PotentialField, {"influence": 0.0}, "influence"),
    (PotentialField, {"influence": 41.0}, "influence"),  # beyond the sensor range of 40
    (PotentialField, {"influence": True}, "influence"),
    (BugFollower, {"follow_distance": 0}, "follow_distance"),
    (BugFollower, {"block_distance": 50.0}, "block_distance"),
    (BugFollower, {"leave_margin": -0.5}, "leave_margin"),
    (BugFollower, {"side": "up"}, "side"),
    (BugFollower, {"sensor_angles": (-90.0, 90.0)}, "sensor_angles must hold a sensor within 45"),
    (PotentialField, {"actions": ()}, "actions"),
    (PotentialField, {"sensor_angles": "x"}, "sensor_angles"),
    (PotentialField, {"sensor_range": -40.0}, "sensor_range"),
])
def test_bad_parameters_raise_naming_them(cls, bad, name):
    args = {"sensor_angles": rnql_envs.DEFAULT_SENSOR_ANGLES, "sensor_range": 40.0, "actions": rnql_envs.DEFAULT_ACTIONS,
            "diagonal": 441.6, **bad}
    with pytest.raises(ReactiveError, match=name):
        cls(args.pop("sensor_angles"), args.pop("sensor_range"), args.pop("actions"), **args)


def test_bad_envs_observations_and_names_raise():
    with pytest.raises(ReactiveError, match="controller must be one of"):
        make_controller("vfh", _env())
    with pytest.raises(ReactiveError, match="discrete actions"):
        PotentialField.for_env(gym.make("RNQL/Navigation-v0", continuous=True))
    with pytest.raises(ReactiveError, match="Navigation-v0"):
        BugFollower.for_env(gym.make("RNQL/Avoidance-v0"))
    with pytest.raises(ReactiveError, match=r"observation must have shape \(7,\)"):
        PotentialField.for_env(_env())(np.ones(5, dtype=np.float32))


def test_the_potential_field_pushes_away_from_a_near_reading():
    field = PotentialField.for_env(_env(), repulsion=0.1, influence=40.0)
    ahead_clear = np.array([1, 1, 1, 1, 1, 0.0, 0.5], dtype=np.float32)  # the goal straight ahead
    right_near = np.array([1, 0.2, 1, 1, 1, 0.0, 0.5], dtype=np.float32)  # an obstacle at -45 degrees, 8 units
    assert field(ahead_clear) == 2  # straight on
    fx, fy = field.force(right_near)
    assert fy > 0 and field(right_near) in (3, 4)  # pushed to the left: a positive (left) turn


def test_tune_reactive_scores_every_configuration_and_refuses_unequal_budgets():
    worlds = reactive_tuning.tuning_worlds(limit=1)[:1]
    grid = {"potential_field": {"a": {"repulsion": 0.01, "influence": 15.0}}, "bug": {"b": dict(DEFAULTS["bug"])}}
    records = reactive_tuning.tune_reactive(worlds, grid, max_steps=500)
    assert [(r["controller"], r["config"], r["runs"], len(r["outcomes"])) for r in records] == [
        ("potential_field", "a", 1, 1), ("bug", "b", 1, 1)]
    with pytest.raises(ReactiveError, match="same number of configurations"):
        reactive_tuning.tune_reactive(worlds, {"potential_field": grid["potential_field"], "bug": {**grid["bug"], "c": {}}})


def test_the_defaults_are_the_choice_of_the_committed_tuning_records():
    grid = reactive_tuning.GRIDS
    assert len(grid["potential_field"]) == len(grid["bug"]) <= 12
    header, records = reactive_tuning.read_tuning(ROOT / reactive_tuning.RECORDS)
    assert header["worlds"] == [w[0] for w in reactive_tuning.tuning_worlds()]
    assert [(r["controller"], r["config"], r["params"]) for r in records] == [
        (name, config, params) for name, configs in grid.items() for config, params in configs.items()]
    assert {name: r["params"] for name, r in reactive_tuning.choose(records).items()} == DEFAULTS


def test_choose_prefers_successes_then_fewer_steps_then_the_earlier():
    rec = [{"controller": "x", "config": c, "success": s, "mean_steps": m}
           for c, s, m in (("a", 3, 90.0), ("b", 4, 200.0), ("c", 4, 100.0), ("d", 4, 100.0), ("e", 0, None))]
    assert reactive_tuning.choose(rec)["x"]["config"] == "c"


def test_the_command_refuses_a_bad_option_with_status_2(capsys):
    with pytest.raises(SystemExit) as stop:
        reactive_tuning.main(["--bogus"])
    assert stop.value.code == 2
