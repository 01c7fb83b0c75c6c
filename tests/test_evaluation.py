"""Lean greedy evaluation (torchrl_rnql.evaluation) and the switching function (eq. 9)."""
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, OneHot
from torchrl.modules import QValueActor

import rnql_envs  # noqa: F401
from torchrl_rnql.testing import assert_rel_close
from torchrl_rnql import BehaviourSwitch, GreedyQPolicy, OSELMQNet, greedy_rollout, summarize_trials, use_avoidance

torch.set_num_threads(1)


def _random_net(n_in, n_act, activation, seed=0, hidden_scale=1.0):
    net = OSELMQNet(n_in, n_act, 16, activation=activation, seed=seed, hidden_scale=hidden_scale)
    with torch.no_grad():
        net.beta.copy_(torch.randn(16, n_act, generator=torch.Generator().manual_seed(seed), dtype=torch.float64))
    return net


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
def test_numpy_greedy_policy_matches_the_torchrl_actor(activation):
    net = _random_net(5, 5, activation, hidden_scale=2.0)
    actor = QValueActor(net, spec=Categorical(5), in_keys=["observation"])
    obs = torch.rand(200, 5, generator=torch.Generator().manual_seed(1))
    torch_actions = actor(TensorDict(observation=obs, batch_size=[200]))["action"]
    policy = GreedyQPolicy(net)
    # numpy's and torch's 16-term dot products, summed in their own orders (cond 1)
    assert_rel_close(torch.as_tensor(policy.q_values(obs.numpy())), net(obs.double()), 1.0, 16, what="Q")
    assert [policy(o) for o in obs.numpy()] == torch_actions.tolist()


def test_greedy_policy_is_a_frozen_copy():
    net = _random_net(5, 5, "sigmoid")
    policy = GreedyQPolicy(net)
    before = policy.q_values(np.ones(5))
    with torch.no_grad():
        net.beta.add_(1.0)
    np.testing.assert_array_equal(policy.q_values(np.ones(5)), before)


def test_greedy_rollout_counts_steps_records_and_stops():
    env = gym.make("RNQL/Avoidance-v0", world="simple", start="nav_1").unwrapped
    straight = lambda obs: 2  # noqa: E731
    r = greedy_rollout(env, straight, max_steps=10_000, record="pose")
    assert r.terminated and bool(r.info["collision"]) and not r.truncated
    assert r.trajectory.shape == (r.steps + 1, 3)
    np.testing.assert_allclose(r.trajectory[0], [96, 176, 0])
    # heading 0 from x = 96: it hits the rectangle or the wall after moving ~2 units a step
    assert np.allclose(np.diff(r.trajectory[:-1, 0]), 2.0)
    capped = greedy_rollout(env, straight, max_steps=5)
    assert capped.steps == 5 and capped.truncated and not capped.terminated
    until = greedy_rollout(env, straight, max_steps=100, until=lambda info: info["pose"][0] > 100)
    assert until.terminated and until.steps == 3


def test_summarize_trials_mean_std_closest_and_nan():
    s = summarize_trials([10, 20, 60, math.nan])
    assert s.n == 3 and s.mean == pytest.approx(30.0)
    assert s.std == pytest.approx(np.std([10, 20, 60], ddof=1))
    assert s.closest_index == 1 and s.closest_value == 20  # |20 - 30| < |10 - 30| < |60 - 30|
    empty = summarize_trials([math.nan])
    assert empty.n == 0 and math.isnan(empty.mean) and empty.closest_index == -1


# ---------------------------------------------------------------------------------- eq. 9
def test_use_avoidance_is_exactly_below_the_safe_distance():
    assert use_avoidance(14.999, 15.0) and not use_avoidance(15.0, 15.0) and not use_avoidance(30.0, 15.0)
    np.testing.assert_array_equal(use_avoidance(np.array([1.0, 15.0, 16.0]), 15.0), [True, False, False])


@pytest.mark.parametrize("spec", [Categorical(5), OneHot(5)])
def test_behaviour_switch_selects_the_module_by_the_minimum_range(spec):
    avoid, goal = _random_net(5, 5, "sigmoid", seed=1), _random_net(2, 5, "sigmoid", seed=2)
    switch = BehaviourSwitch(avoid, goal, spec, num_ranges=5, sensor_range=40.0, safe_distance=15.0)
    g = torch.Generator().manual_seed(3)
    ranges = 0.2 + 0.8 * torch.rand(400, 5, generator=g)  # normalised: min * 40 straddles d_s = 15
    goal_feats = torch.rand(400, 2, generator=g) * 2 - 1
    obs = torch.cat([ranges, goal_feats], -1)
    td = switch(TensorDict(observation=obs, batch_size=[400]))
    expect_avoid = ranges.min(-1).values * 40.0 < 15.0
    assert 50 < int(expect_avoid.sum()) < 350
    assert torch.equal(td["behaviour"].squeeze(-1), expect_avoid)
    index = td["action"].long().argmax(-1) if isinstance(spec, OneHot) else td["action"]
    expected = torch.where(expect_avoid, avoid(ranges).argmax(-1), goal(goal_feats).argmax(-1))
    assert torch.equal(index, expected)
    if isinstance(spec, OneHot):
        assert bool((td["action"].long().sum(-1) == 1).all())
    numpy_policy = switch.numpy_policy()
    assert [numpy_policy(o) for o in obs.numpy()] == expected.tolist()


def test_behaviour_switch_rejects_bad_input():
    avoid, goal = _random_net(5, 5, "sigmoid"), _random_net(2, 5, "sigmoid")
    with pytest.raises(ValueError, match="safe_distance"):
        BehaviourSwitch(avoid, goal, Categorical(5), num_ranges=5, sensor_range=40.0, safe_distance=0.0)
    switch = BehaviourSwitch(avoid, goal, Categorical(5), num_ranges=5, sensor_range=40.0)
    with pytest.raises(ValueError, match="ranges"):
        switch(TensorDict(observation=torch.rand(2, 5), batch_size=[2]))


def _mlp():
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(5, 32), torch.nn.ReLU(), torch.nn.Linear(32, 32), torch.nn.Tanh(),
                               torch.nn.Linear(32, 5))


@pytest.mark.parametrize("kind", ["sigmoid", "tanh", "rbf", "mlp"])
def test_greedy_policy_rows_of_a_batch_are_computed_as_alone(kind):
    # lockstep_rollouts relies on this: a run's actions do not depend on the runs beside it
    policy = GreedyQPolicy(_mlp() if kind == "mlp" else _random_net(5, 5, kind, hidden_scale=2.0))
    rng = np.random.default_rng(3)
    for size in (1, 2, 3, 4, 7, 16, 80):
        batch = rng.uniform(0, 1, (size, 5)).astype(np.float32)
        q = policy.q_values(batch)
        np.testing.assert_array_equal(q, np.stack([policy.q_values(o) for o in batch]))  # bit for bit
        assert policy.actions(batch).tolist() == [policy(o) for o in batch]


def test_lockstep_rollouts_are_the_single_runs_step_for_step():
    from torchrl_rnql.evaluation import lockstep_rollouts
    from torchrl_rnql.experiments.behaviours import StallDetector

    net = _random_net(5, 5, "sigmoid", seed=4, hidden_scale=3.0)
    policy = GreedyQPolicy(net)
    starts = ["nav_1", "nav_2", "nav_3", "nav_4"]
    make = lambda: gym.make("RNQL/Avoidance-v0", world="complex").unwrapped  # noqa: E731
    runs = lockstep_rollouts([make() for _ in starts], policy, max_steps=2000, options=[{"start": s} for s in starts],
                             untils=[StallDetector() for _ in starts])
    for start, run in zip(starts, runs):
        alone = greedy_rollout(make(), policy, max_steps=2000, options={"start": start}, until=StallDetector())
        assert (run.steps, run.outcome, run.total_reward) == (alone.steps, alone.outcome, alone.total_reward)
        np.testing.assert_array_equal(run.info["pose"], alone.info["pose"])
    # a plain callable (no .actions) is asked once per run and gives the same runs
    plain = lockstep_rollouts([make() for _ in starts], lambda o: policy(o), max_steps=2000,
                              options=[{"start": s} for s in starts], untils=[StallDetector() for _ in starts])
    assert [(r.steps, r.outcome) for r in plain] == [(r.steps, r.outcome) for r in runs]


def test_lockstep_rollouts_stop_after_the_step_of_the_first_failure():
    from torchrl_rnql.evaluation import lockstep_rollouts

    envs = [gym.make("RNQL/Avoidance-v0", world="simple").unwrapped for _ in range(2)]
    straight = lambda obs: 2  # noqa: E731
    # driving straight, the robot collides after 85 steps from nav_1 and after 118 from nav_2
    alone = [greedy_rollout(env, straight, max_steps=10_000, options={"start": s}) for env, s in zip(envs, ["nav_1", "nav_2"])]
    assert [r.outcome for r in alone] == ["collision", "collision"] and alone[0].steps < alone[1].steps
    runs = lockstep_rollouts(envs, straight, max_steps=10_000, options=[{"start": "nav_1"}, {"start": "nav_2"}],
                             failed=lambda r: r.outcome == "collision")
    assert runs[0].steps == alone[0].steps and runs[1] is None  # nav_2's run stopped, unfinished
    both = lockstep_rollouts(envs, straight, max_steps=10_000, options=[{"start": "nav_1"}, {"start": "nav_2"}])
    assert [r.steps for r in both] == [r.steps for r in alone]
    one = lockstep_rollouts(envs, straight, max_steps=3, options=[{"start": "nav_1"}, None])
    assert [r.outcome for r in one] == ["cap", "cap"] and [r.steps for r in one] == [3, 3]
    with pytest.raises(ValueError, match="2 environments but 1 options"):
        lockstep_rollouts(envs, straight, max_steps=3, options=[None])
