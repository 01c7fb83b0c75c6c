"""rnql_envs.vector: the robot envs' own gymnasium VectorEnv against gymnasium's SyncVectorEnv of single envs."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import rnql_envs
from rnql_envs.vector import AvoidanceVectorEnv, GoalSeekingVectorEnv, RobotVectorEnv

AVOID = "RNQL/Avoidance-v0"
LIMIT = 25  # short episodes: both truncations and collisions


def test_make_vec_finds_the_registered_vector_env():
    for mode in ("vector_entry_point", None):  # the id's vector entry point is also make_vec's default
        envs = gym.make_vec(AVOID, num_envs=3, vectorization_mode=mode, world="complex")
        assert isinstance(envs, AvoidanceVectorEnv) and envs.num_envs == 3
        assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
        assert envs.max_episode_steps == 1000  # the registered limit, as gymnasium.make's TimeLimit
        assert envs.envs[0].world.name == "complex"
        assert envs.observation_space.shape == (3, 5) and envs.action_space.shape == (3,)
        envs.close()
    goal = gym.make_vec("RNQL/GoalSeeking-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert isinstance(goal, GoalSeekingVectorEnv) and not goal.compiled and goal.max_episode_steps == 500


def _drive(envs, actions, mode):
    """Step ``envs`` through ``actions`` [T, N], resetting ended copies by mask in DISABLED mode."""
    rows = [envs.reset(seed=[3, 17, 17, 1000])]
    for a in actions:
        out = envs.step(a)
        rows.append(out)
        ended = out[2] | out[3]
        if mode == AutoresetMode.DISABLED and ended.any():
            rows.append(envs.reset(options={"reset_mask": ended}))
    return rows


def _equal(a, b):
    if isinstance(a, dict):
        assert set(a) == set(b)
        return all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) and a.dtype == object:
        return all(_equal(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.name)
@pytest.mark.parametrize("compiled", [True, False])
def test_each_autoreset_mode_equals_syncvectorenv(mode, compiled):
    actions = np.random.default_rng(0).integers(0, 5, (150, 4))
    actions[:, 2] = actions[:, 1]  # same seed, same actions: the same trajectory
    ours = gym.make_vec(AVOID, num_envs=4, vectorization_mode="vector_entry_point", max_episode_steps=LIMIT,
                        autoreset_mode=mode, compiled=compiled, info_keys=("pose", "collision") if not compiled else ())
    theirs = gym.make_vec(AVOID, num_envs=4, vectorization_mode="sync", max_episode_steps=LIMIT,
                          vector_kwargs={"autoreset_mode": mode})
    keys = ours.info_keys
    for t, (a, b) in enumerate(zip(_drive(ours, actions, mode), _drive(theirs, actions, mode))):
        for x, y in zip(a[:-1], b[:-1]):
            assert np.array_equal(x, y), t
        infos = {k: v for k, v in b[-1].items() if k.lstrip("_") in (*keys, "final_obs", "final_info")}
        if "final_info" in infos:
            infos["final_info"] = {k: v for k, v in infos["final_info"].items() if k.lstrip("_") in keys}
        assert _equal(a[-1], infos), t
    ends = sum(int((row[2] | row[3]).any()) for row in _drive(ours, actions, mode) if len(row) == 5)
    assert ends >= 5


def test_seeds_follow_gymnasiums_rule_and_none_continues_a_copy():
    envs = AvoidanceVectorEnv(3)
    single = [rnql_envs.AvoidanceEnv() for _ in range(3)]
    obs, _ = envs.reset(seed=7)
    assert all(np.array_equal(obs[i], single[i].reset(seed=7 + i)[0]) for i in range(3))
    obs, _ = envs.reset(seed=[1, None, 3])
    assert np.array_equal(obs[0], single[0].reset(seed=1)[0])
    assert np.array_equal(obs[1], single[1].reset()[0])  # its own np_random, continued
    assert np.array_equal(obs[2], single[2].reset(seed=3)[0])


def test_a_stall_truncates_and_is_marked():
    from torchrl_rnql.experiments.behaviours import StallDetector

    for compiled in (True, False):
        envs = AvoidanceVectorEnv(1, start="nav_1", world="simple", stall_rule=(100, 20.0), compiled=compiled)
        envs.reset()
        detector, single = StallDetector(), rnql_envs.AvoidanceEnv("simple", start="nav_1")
        single.reset()
        for t in range(1, 400):  # turning on the spot
            _, _, terminated, truncated, infos = envs.step(np.array([4]))
            stalled = detector(single.step(4)[4])
            assert bool(infos["stalled"][0]) == stalled and bool(truncated[0]) == stalled, (compiled, t)
            if stalled:
                break
        assert stalled and t > 100 and not terminated[0]
        assert envs.envs[0].steps == t and envs.envs[0]._reset_needed is None  # the env itself did not end


def test_bad_input_is_refused_and_changes_nothing():
    envs = AvoidanceVectorEnv(2)
    envs.reset(seed=0)
    before = [e.pose for e in envs.envs]
    for bad in (np.array([0, 5]), np.array([0]), np.array([0.5, 1.0]), np.array([-1, 0])):
        with pytest.raises(ValueError, match="action"):
            envs.step(bad)
    assert [e.pose for e in envs.envs] == before and all(e.steps == 0 for e in envs.envs)
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.zeros(2, dtype=bool)})
    with pytest.raises(ValueError, match="2 seeds"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(TypeError, match="unwrapped"):
        RobotVectorEnv(envs=[gym.make(AVOID)])
    with pytest.raises(ValueError, match="same observation shape"):
        RobotVectorEnv(envs=[rnql_envs.AvoidanceEnv(), rnql_envs.AvoidanceEnv(num_sensors=7)])
    with pytest.raises(ValueError, match="num_envs"):
        AvoidanceVectorEnv(0)
    with pytest.raises(RuntimeError, match="never reset"):
        AvoidanceVectorEnv(1, autoreset_mode=AutoresetMode.SAME_STEP).step(np.array([0]))


def test_disabled_mode_leaves_an_ended_copy_as_it_ended():
    envs = AvoidanceVectorEnv(2, max_episode_steps=3, autoreset_mode="Disabled")
    envs.reset(seed=[0, 1])
    for _ in range(3):
        envs.step(np.array([2, 2]))
    pose = envs.envs[0].pose
    _, rewards, _, truncated, _ = envs.step(np.array([2, 2]))
    assert truncated.all() and (rewards == 0).all() and envs.envs[0].pose == pose
    assert envs.copy_info(0)["pose"].tolist() == list(pose)
