"""Tests of torchrl_rnql.vector_env.SeededVectorEnv: per-copy trajectories equal single seeded envs."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

import rnql_envs  # noqa: F401  (registers the ids)
from torchrl_rnql.vector_env import SeededVectorEnv, seed_chain

AVOID = "RNQL/Avoidance-v0"
LIMIT = 25  # short episodes: every test crosses both truncations and collisions


def _reference(env_id, seed, actions, *, max_episode_steps=LIMIT, **kwargs):
    """One gymnasium env (gymnasium.make, with its TimeLimit): reset(seed=seed), then the actions,
    resetting unseeded after each end. Returns per step (obs, reward, terminated, truncated) arrays."""
    env = gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
    env.reset(seed=seed)
    rows = []
    for a in actions:
        obs, reward, term, trunc, info = env.step(int(a))
        rows.append((obs, np.float32(reward), term, trunc, info))
        if term or trunc:
            env.reset()
    env.close()
    return rows


def _run(env, actions):
    """``step_and_maybe_reset`` with the given ``[T, N]`` actions; returns the stacked step tensordicts."""
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = torch.as_tensor(a)
        step, td = env.step_and_maybe_reset(td)
        out.append(step.clone())
    return torch.stack(out, 1)  # [N, T]


def _assert_copy_matches(data, i, reference):
    obs = data["next", "observation"][i].numpy()
    for t, (o, r, term, trunc, _) in enumerate(reference):
        assert np.array_equal(obs[t], o), (i, t)
        assert data["next", "reward"][i, t, 0].item() == r, (i, t)
        assert bool(data["next", "terminated"][i, t, 0]) == term, (i, t)
        assert bool(data["next", "truncated"][i, t, 0]) == trunc, (i, t)
        assert bool(data["next", "done"][i, t, 0]) == (term or trunc), (i, t)


@pytest.mark.parametrize("unwrapped", [True, False])
def test_each_copy_equals_a_single_gymnasium_env_with_its_seed(unwrapped):
    seeds = [3, 17, 17, 1000]  # a repeated seed: copies share nothing but their seed
    steps = 120
    actions = np.random.default_rng(0).integers(0, 5, (steps, len(seeds)))
    actions[:, 2] = actions[:, 1]  # same seed, same actions: the same trajectory
    env = SeededVectorEnv(AVOID, seeds, max_episode_steps=LIMIT, unwrapped=unwrapped)
    data = _run(env, actions)
    assert data.shape == (len(seeds), steps)
    for i, seed in enumerate(seeds):
        reference = _reference(AVOID, seed, actions[:, i])
        _assert_copy_matches(data, i, reference)
    ends = data["next", "done"].sum().item()
    assert data["next", "truncated"].any() and data["next", "terminated"].any() and ends >= len(seeds)
    assert torch.equal(data[1]["next", "observation"], data[2]["next", "observation"])
    env.close()


def test_each_copy_equals_torchrl_gymenv_reset_with_its_seed():
    seeds = [5, 6]
    steps = 80
    actions = np.random.default_rng(1).integers(0, 5, (steps, len(seeds)))
    data = _run(SeededVectorEnv(AVOID, seeds, max_episode_steps=LIMIT, world="complex"), actions)
    for i, seed in enumerate(seeds):
        single = GymEnv(AVOID, categorical_action_encoding=True, max_episode_steps=LIMIT, world="complex")
        td = single.reset(seed=seed)
        assert torch.equal(td["observation"], data[i, 0]["observation"])
        for t in range(steps):
            td["action"] = torch.tensor(int(actions[t, i]))
            step, td = single.step_and_maybe_reset(td)
            for key in ("observation", "reward", "done", "terminated", "truncated"):
                assert torch.equal(step["next", key], data[i, t]["next", key]), (i, t, key)


def test_a_generic_env_with_unbounded_observations_works():
    seeds = [0, 1, 2]
    actions = np.random.default_rng(2).integers(0, 2, (60, 3))
    env = SeededVectorEnv("CartPole-v1", seeds, max_episode_steps=LIMIT)
    assert env.observation_spec["observation"].shape == (3, 4)
    data = _run(env, actions)
    for i, seed in enumerate(seeds):
        _assert_copy_matches(data, i, _reference("CartPole-v1", seed, actions[:, i]))
    check_env_specs(env)


def test_partial_reset_resets_only_the_marked_copies():
    seeds = [11, 12, 13]
    env = SeededVectorEnv(AVOID, seeds, max_episode_steps=1000)
    refs = [gym.make(AVOID).unwrapped for _ in seeds]
    first = [r.reset(seed=s)[0] for r, s in zip(refs, seeds)]
    td = env.reset()
    assert np.array_equal(td["observation"].numpy(), np.stack(first))
    for _ in range(3):  # three straight steps: no collision from a start with 15 units of clearance
        td["action"] = torch.full((3,), 2)
        td = env.step(td)["next"].clone()
        for r in refs:
            r.step(2)
    before = td["observation"].clone()
    td["_reset"] = torch.tensor([[True], [False], [True]])
    td = env.reset(td)
    assert "_reset" not in td.keys()
    assert torch.equal(td["observation"][1], before[1])
    for i in (0, 2):  # unseeded second reset, continuing the copy's own np_random
        assert np.array_equal(td["observation"][i].numpy(), refs[i].reset()[0])
        assert not torch.equal(td["observation"][i], before[i])
    # copy 1 kept its episode: its next step equals the reference's next step
    td["action"] = torch.full((3,), 2)
    out = env.step(td)["next"]
    assert np.array_equal(out["observation"][1].numpy(), refs[1].step(2)[0])
    assert env._elapsed[:, 0].tolist() == [1, 4, 1]


def test_stepping_a_done_copy_without_reset_raises():
    env = SeededVectorEnv(AVOID, [0, 1], max_episode_steps=2)
    td = env.reset()
    td["action"] = torch.zeros(2, dtype=torch.int64)
    td = env.step(td)["next"]
    td["action"] = torch.zeros(2, dtype=torch.int64)
    out = env.step(td)["next"]
    assert out["truncated"].all()
    with pytest.raises(RuntimeError, match=r"copies \[0, 1\] are done"):
        env.step(out.set("action", torch.zeros(2, dtype=torch.int64)))
    fresh = env.reset()
    with pytest.raises(ValueError, match=r"actions in \[0, 5\)"):
        env.step(fresh.set("action", torch.tensor([0, 5])))
    assert env._elapsed[:, 0].tolist() == [0, 0]  # nothing stepped
    with pytest.raises(RuntimeError, match="never reset"):
        SeededVectorEnv(AVOID, [0]).rand_step(TensorDict(batch_size=[1]))


@pytest.mark.parametrize("categorical", [True, False])
def test_specs_pass_check_env_specs_and_match_gymenv(categorical):
    env = SeededVectorEnv(AVOID, [0, 1, 2, 3], categorical_action_encoding=categorical,
                          info_keys=("pose", "collision", "min_range"))
    check_env_specs(env)
    single = GymEnv(AVOID, categorical_action_encoding=categorical)
    assert env.batch_size == (4,)
    assert env.action_spec.shape == (4, *single.action_spec.shape)
    assert env.action_spec.dtype == single.action_spec.dtype
    assert type(env.action_spec) is type(single.action_spec)
    for key in ("reward", "done", "terminated", "truncated"):
        ours, theirs = env.output_spec[("full_reward_spec" if key == "reward" else "full_done_spec", key)], \
            single.output_spec[("full_reward_spec" if key == "reward" else "full_done_spec", key)]
        assert ours.shape == (4, *theirs.shape) and ours.dtype == theirs.dtype, key
    obs, single_obs = env.observation_spec["observation"], single.observation_spec["observation"]
    assert obs.shape == (4, 5) and obs.dtype == single_obs.dtype
    assert torch.equal(obs.space.low[0], single_obs.space.low) and torch.equal(obs.space.high[0], single_obs.space.high)
    assert env.observation_spec["pose"].shape == (4, 3) and env.observation_spec["pose"].dtype == torch.float64
    assert env.observation_spec["collision"].dtype == torch.bool


def test_info_keys_follow_the_step_and_reset_info():
    env = SeededVectorEnv(AVOID, [4, 5], max_episode_steps=LIMIT, info_keys=("pose", "collision", "min_range"))
    actions = np.random.default_rng(3).integers(0, 5, (60, 2))
    data = _run(env, actions)
    for i, seed in enumerate([4, 5]):
        ref = gym.make(AVOID).unwrapped
        _, info = ref.reset(seed=seed)
        assert np.array_equal(data[i, 0]["pose"].numpy(), info["pose"])
        for t, (_, _, term, _, info) in enumerate(_reference(AVOID, seed, actions[:, i])):
            assert np.array_equal(data[i, t]["next", "pose"].numpy(), info["pose"])
            assert data[i, t]["next", "min_range"].item() == info["min_range"]
            assert bool(data[i, t]["next", "collision"]) == bool(info["collision"]) == term


def test_maybe_reset_gives_what_envbase_maybe_reset_gives():
    """The direct partial reset equals EnvBase's ``_reset`` mask round trip, entry for entry and dtype
    for dtype, with info keys and the policy's extra entries (which a reset copy gets as 0)."""
    from torchrl.envs import EnvBase

    def rollout(generic):
        env = SeededVectorEnv(AVOID, [3, 4, 5, 6], max_episode_steps=LIMIT, info_keys=("pose", "collision"))
        if generic:
            env.maybe_reset = EnvBase.maybe_reset.__get__(env)
        g = torch.Generator().manual_seed(0)
        td, out = env.reset(), []
        for _ in range(120):
            td["action"] = torch.randint(0, 5, (4,), generator=g)
            td["action_value"] = torch.randn(4, 5, generator=g)
            step, td = env.step_and_maybe_reset(td)
            out.append((step.clone(), td.clone()))
        return out

    resets = 0
    for (step, td), (step_ref, td_ref) in zip(rollout(False), rollout(True)):
        resets += int(step["next", "done"].any())
        for got, want in ((step, step_ref), (td, td_ref)):
            assert set(got.keys(True, True)) == set(want.keys(True, True))
            for key in want.keys(True, True):
                assert got[key].dtype == want[key].dtype and torch.equal(got[key], want[key]), key
    assert resets >= 5  # collisions and truncations both reset copies


def test_collector_autoresets_only_done_copies_and_keeps_each_copy_seeded():
    seeds = [21, 22, 23, 24]
    n, t = len(seeds), 40
    torch.manual_seed(0)
    env = SeededVectorEnv(AVOID, seeds, max_episode_steps=LIMIT, info_keys=("collision",))
    collector = Collector(env, None, frames_per_batch=n * t, total_frames=2 * n * t)
    batches = [b.clone() for b in collector]
    collector.shutdown()
    assert [b.shape for b in batches] == [torch.Size([n, t])] * 2
    data = torch.cat(batches, 1)
    actions = data["action"].numpy().T  # [2t, n], the random policy's actions
    for i, seed in enumerate(seeds):
        _assert_copy_matches(data, i, _reference(AVOID, seed, actions[:, i]))
    assert data["next", "done"].any()


def test_set_seed_uses_serialenvs_seed_chain_at_the_next_reset():
    env = SeededVectorEnv(AVOID, num_envs=3)
    assert env.seeds == [None] * 3
    nxt = env.set_seed(7)
    chain = seed_chain(7, 4)
    assert env.seeds == chain[:3] and nxt == chain[3]
    serial = SerialEnv(3, lambda: GymEnv(AVOID))
    assert serial.set_seed(7) == nxt
    td = env.reset()
    for i, s in enumerate(chain[:3]):
        assert np.array_equal(td["observation"][i].numpy(), gym.make(AVOID).reset(seed=s)[0])
    td = env.reset(seed=[1, None, 3])  # per-copy seeds through reset; None continues the copy's stream
    assert np.array_equal(td["observation"][0].numpy(), gym.make(AVOID).reset(seed=1)[0])
    assert np.array_equal(td["observation"][2].numpy(), gym.make(AVOID).reset(seed=3)[0])
    serial.close()


def test_wrappers_that_change_the_data_are_never_dropped():
    env_id = "TestVectorEnvDoubledReward-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda: gym.wrappers.TransformReward(
            gym.make("CartPole-v1").unwrapped, lambda r: 2.0 * r), max_episode_steps=LIMIT)
    with pytest.raises(ValueError, match=r"drop the wrappers \['TransformReward'\]"):
        SeededVectorEnv(env_id, [0])
    env = SeededVectorEnv(env_id, [0, 1], unwrapped=False)
    data = _run(env, np.zeros((30, 2), dtype=np.int64))
    assert (data["next", "reward"] == 2.0).all()
    assert data["next", "done"].any()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="seeds"):
        SeededVectorEnv(AVOID)
    with pytest.raises(ValueError, match="one seed per copy"):
        SeededVectorEnv(AVOID, [1, 2], num_envs=3)
    with pytest.raises(TypeError, match="Discrete action"):
        SeededVectorEnv(AVOID, [0], continuous=True)
    with pytest.raises(KeyError, match="nothing"):
        SeededVectorEnv(AVOID, [0], info_keys=("nothing",))
    with pytest.raises(ValueError, match="own keys"):
        SeededVectorEnv(AVOID, [0], info_keys=("reward",))
    with pytest.raises(ValueError, match="max_episode_steps"):
        SeededVectorEnv(AVOID, [0], max_episode_steps=0)
    with pytest.raises(TypeError, match="unexpected keyword"):
        SeededVectorEnv(AVOID, [0]).reset(bogus=1)


def test_type_checks_and_transforms_still_work():
    from torchrl.envs import RewardSum, StepCounter, TransformedEnv

    env = SeededVectorEnv(AVOID, [8, 9], max_episode_steps=LIMIT, device="cpu")
    env.run_type_checks = True  # EnvBase's own step post-processing and type checks
    actions = np.random.default_rng(4).integers(0, 5, (50, 2))
    data = _run(env, actions)
    for i, seed in enumerate([8, 9]):
        _assert_copy_matches(data, i, _reference(AVOID, seed, actions[:, i]))
    transformed = TransformedEnv(SeededVectorEnv(AVOID, [8, 9], max_episode_steps=LIMIT), StepCounter())
    transformed.append_transform(RewardSum())
    check_env_specs(transformed)
    rollout = transformed.rollout(60, break_when_any_done=False)
    assert rollout["next", "step_count"].max().item() == LIMIT
