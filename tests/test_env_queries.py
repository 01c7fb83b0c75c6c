"""The environments' direct Chipmunk queries (rnql_envs._queries) against pymunk's public ones."""
import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

import rnql_envs  # noqa: F401
from rnql_envs._queries import SpaceQueries
from rnql_envs.robot import OBSTACLE_FILTER


def _env(world):
    env_id = "RNQL/GoalSeeking-v0" if world == "open" else "RNQL/Navigation-v0"
    env = gym.make(env_id, world=world).unwrapped
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("world", ["simple", "complex", "maze", "open"])
def test_direct_queries_answer_as_pymunks_public_queries(world):
    env = _env(world)
    fast, public = SpaceQueries(env.space, OBSTACLE_FILTER), SpaceQueries(env.space, OBSTACLE_FILTER, fast=False)
    assert fast.fast and not public.fast
    rng = np.random.default_rng(1)
    w, h = env.world.width, env.world.height
    hits = overlaps = 0
    for _ in range(3000):
        x, y, theta = rng.uniform(-5, w + 5), rng.uniform(-5, h + 5), rng.uniform(-math.pi, math.pi)
        for radius in (0.0, 1.5):
            dx, dy = rng.uniform(-1, 1, 2) * rng.uniform(1, 150)
            a = fast.ray_fraction(x, y, x + dx, y + dy, radius)
            assert a == public.ray_fraction(x, y, x + dx, y + dy, radius)  # bit for bit
            hits += a < 1.0
        o = fast.overlaps(env.body.body, env.body.shape, x, y, theta)
        assert o == public.overlaps(env.body.body, env.body.shape, x, y, theta)
        overlaps += o
    assert hits > 1000 and overlaps > 100  # both answers were exercised


def test_env_steps_are_those_of_the_public_queries():
    env, ref = _env("complex"), _env("complex")
    ref.sensor._queries = SpaceQueries(ref.space, OBSTACLE_FILTER, fast=False)
    ref.body._queries = SpaceQueries(ref.space, OBSTACLE_FILTER, fast=False)
    rng = np.random.default_rng(2)
    for a in rng.integers(0, 5, 3000).tolist():
        out, want = env.step(a), ref.step(a)
        np.testing.assert_array_equal(out[0], want[0])
        assert out[1:4] == want[1:4]
        np.testing.assert_array_equal(out[4]["pose"], want[4]["pose"])
        if out[2] or out[3]:
            env.reset(seed=a)
            ref.reset(seed=a)
    assert ref.sensor._queries.space is ref.space and not ref.sensor._queries.fast


def test_envs_with_bound_queries_copy_and_pickle():
    env = _env("simple")
    env.step(0)
    copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    want = env.step(1)[0]
    for other in copies:
        np.testing.assert_array_equal(other.step(1)[0], want)
        assert other.sensor._queries.space is other.space
