"""The three registered environments: API contracts, rewards (paper eqs. 32-36), determinism, checkers."""

import importlib.util
import math
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker

import rnql_envs
from rnql_envs import AvoidanceEnv, GoalSeekingEnv, NavigationEnv, World
from rnql_envs.rewards import avoidance_reward, goal_seeking_reward, navigation_reward, repulsive_potential

IDS = list(rnql_envs.ENV_IDS)
WORLDS = ["open", "simple", "complex", "maze"]
INFO_KEYS = {"pose", "ranges", "min_range", "collision", "goal_distance"}
HAS_PYGAME = importlib.util.find_spec("pygame") is not None


def test_ids_are_registered_on_import():
    for env_id, (entry_point, max_steps) in rnql_envs.ENV_IDS.items():
        spec = gym.spec(env_id)
        assert spec.entry_point == entry_point
        assert spec.max_episode_steps == max_steps


def test_import_pulls_in_no_torch():
    code = "import sys, rnql_envs; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=os.path.dirname(__file__))


@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
@pytest.mark.parametrize("world", WORLDS)
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_is_clean(env_id, world, render_mode, continuous):
    env = gym.make(env_id, world=world, render_mode=render_mode, continuous=continuous)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # The alternative render modes are rebuilt through the spec; human needs pygame.
        check_env(env.unwrapped, skip_render_check=not HAS_PYGAME)
        if render_mode is not None:
            env_render_passive_checker(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


@pytest.mark.skipif(not HAS_PYGAME, reason="pygame (the 'render' extra) is not installed")
@pytest.mark.parametrize("env_id", IDS)
def test_human_render_mode(env_id, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make(env_id, render_mode="human")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


def test_human_render_mode_without_pygame_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)  # import pygame now raises ImportError
    env = gym.make("RNQL/Avoidance-v0", render_mode="human")
    with pytest.raises(gym.error.DependencyNotInstalled, match=r"torchrl-rnql\[render\]"):
        env.reset(seed=0)


@pytest.mark.parametrize("env_id", IDS)
def test_torchrl_check_env_specs(env_id):
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    check_env_specs(GymEnv(env_id))
    check_env_specs(GymEnv(env_id, world="complex", continuous=True))


def test_observation_layouts_and_info_keys():
    kwargs = dict(world="complex", start="nav_2", goal=(180, 262))
    envs = {"avoid": AvoidanceEnv(**kwargs), "seek": GoalSeekingEnv(**kwargs), "nav": NavigationEnv(**kwargs)}
    outs = {k: e.reset(seed=0) for k, e in envs.items()}
    diagonal = math.hypot(270, 350)
    for _, info in outs.values():
        assert set(info) == INFO_KEYS
        np.testing.assert_allclose(info["pose"], [48, 165, 0])
        assert info["min_range"] == pytest.approx(info["ranges"].min())
        # numpy scalars, so that TorchRL's default_info_dict_reader can take them
        assert isinstance(info["collision"], np.bool_) and not info["collision"]
        assert isinstance(info["min_range"], np.float64) and isinstance(info["goal_distance"], np.float64)
        assert info["goal_distance"] == pytest.approx(math.hypot(180 - 48, 262 - 165))
    obs, info = outs["avoid"]
    assert obs.dtype == np.float32 and obs.shape == (5,)
    np.testing.assert_allclose(obs, info["ranges"] / 40.0, rtol=1e-6)
    expected_goal = [math.atan2(262 - 165, 180 - 48) / math.pi, math.hypot(180 - 48, 262 - 165) / diagonal]
    obs, _ = outs["seek"]
    assert obs.dtype == np.float32 and obs.shape == (2,)
    np.testing.assert_allclose(obs, expected_goal, rtol=1e-6)
    obs, info = outs["nav"]
    assert obs.dtype == np.float32 and obs.shape == (7,)
    np.testing.assert_allclose(obs, np.r_[info["ranges"] / 40.0, expected_goal], rtol=1e-6)
    obs, reward, terminated, truncated, info = envs["nav"].step(2)
    assert set(info) == INFO_KEYS
    assert isinstance(reward, float) and type(terminated) is bool and type(truncated) is bool
    np.testing.assert_allclose(info["pose"], [50, 165, 0])


def test_sensor_options_change_the_observation():
    env = AvoidanceEnv("simple", num_sensors=9, sensor_range=60.0)
    assert env.observation_space.shape == (9,)
    assert env.sensor.angles_deg == tuple(np.linspace(-90, 90, 9))
    env = NavigationEnv("simple", sensor_angles=[-30, 30, 180])
    obs, info = env.reset(seed=1)
    assert obs.shape == (5,) and info["ranges"].shape == (3,)


def test_collision_gives_minus_one_and_terminates():
    env = AvoidanceEnv("open", start=(260.0, 100.0, 0.0))  # front edge 6 units from the wall x = 270
    env.reset(seed=0)
    rewards, terminated = [], False
    while not terminated:
        _, reward, terminated, _, info = env.step(2)
        rewards.append(reward)
    assert rewards[-1] == -1.0 and info["collision"]
    assert len(rewards) == 3  # x = 262, 264: clear; 266: front edge at 270 touches
    assert all(-1.0 <= r <= 0.0 for r in rewards[:-1])


def test_avoidance_reward_is_the_clipped_repulsive_potential():
    ranges = [5.0, 40.0, 12.0]
    u = repulsive_potential(ranges, 40.0, 10.0)
    assert u == pytest.approx(0.5 * 10.0 * ((1 / 5 - 1 / 40) ** 2 + (1 / 12 - 1 / 40) ** 2))
    assert repulsive_potential([40.0, 50.0], 40.0, 10.0) == 0.0
    assert avoidance_reward(0.0, u, False) == pytest.approx(-u)
    assert avoidance_reward(0.0, 7.0, False) == -1.0
    assert avoidance_reward(0.3, 0.1, False, mode="difference") == pytest.approx(0.2)
    assert avoidance_reward(0.0, 5.0, False, mode="difference") == -1.0
    assert avoidance_reward(0.0, 0.0, True) == -1.0
    # The forward term (our decision): forward_reward * (1 - |omega| / omega_max), total clipped to [-1, 1].
    assert avoidance_reward(0.0, u, False, turn_fraction=0.5, forward_reward=0.1) == pytest.approx(0.05 - u)
    assert avoidance_reward(0.0, 0.0, False, turn_fraction=0.0, forward_reward=0.1) == pytest.approx(0.1)
    assert avoidance_reward(0.0, 7.0, False, turn_fraction=1.0, forward_reward=0.1) == -1.0
    # In the environment: the reward is -U_rep of the new readings (default k = 100) plus the
    # forward term of the action taken (actions 0..4 turn -30, -15, 0, 15, 30 degrees).
    for action, turn in [(2, 0.0), (3, 0.5), (0, 1.0)]:
        env = AvoidanceEnv("simple", start="nav_2")
        env.reset(seed=0)
        _, reward, _, _, info = env.step(action)
        expected = 0.1 * (1 - turn) - min(1.0, repulsive_potential(info["ranges"], 40.0, 100.0))
        assert reward == pytest.approx(max(-1.0, expected))
    with pytest.raises(ValueError, match="forward_reward"):
        AvoidanceEnv("simple", forward_reward=-0.1)


def test_goal_seeking_reward_is_the_attractive_difference():
    assert goal_seeking_reward(10.0, 8.0, 2.0, False) == 1.0
    assert goal_seeking_reward(10.0, 11.0, 2.0, False) == -0.5
    assert goal_seeking_reward(10.0, 4.0, 2.0, True) == 1.0
    assert navigation_reward(10.0, 9.0, 2.0, 0.0, 0.2, reached=False, collided=False) == pytest.approx(0.3)
    env = GoalSeekingEnv("open", start=(100.0, 100.0, 0.0), goal=(150.0, 100.0))
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(2)
    assert reward == pytest.approx(1.0) and not terminated
    assert info["goal_distance"] == pytest.approx(48.0)
    _, reward, _, _, _ = env.step(4)  # turn 30 degrees while moving: less than 2 units closer
    assert 0.0 < reward < 1.0


def test_goal_seeking_terminates_at_the_goal_with_plus_one():
    env = GoalSeekingEnv("open", start=(100.0, 100.0, 0.0), goal=(120.0, 100.0))
    env.reset(seed=0)
    steps = 0
    while True:
        _, reward, terminated, _, info = env.step(2)
        steps += 1
        if terminated:
            break
    assert reward == 1.0 and info["goal_distance"] < 5.0 and steps == 8  # 20 - 2 * 8 = 4 < 5


def test_goal_seeking_terminates_on_the_wall():
    env = GoalSeekingEnv("open", start=(10.0, 100.0, math.pi))
    env.reset(seed=0)
    for _ in range(10):
        _, reward, terminated, _, info = env.step(2)
        if terminated:
            break
    assert terminated and reward == -1.0 and info["collision"]


def test_navigation_terminates_at_goal_or_collision():
    env = NavigationEnv("open", start=(100.0, 100.0, 0.0), goal=(110.0, 100.0))
    env.reset(seed=0)
    env.step(2), env.step(2)
    _, reward, terminated, _, _ = env.step(2)
    assert terminated and reward == 1.0
    env = NavigationEnv("open", start=(264.0, 100.0, 0.0))  # next front edge: 270
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(2)
    assert terminated and reward == -1.0 and info["collision"]
    assert env.needs_avoidance(np.array([1, 1, 0.3, 1, 1, 0, 0.5])) and not env.needs_avoidance(np.ones(7))


def test_named_and_explicit_starts_and_reset_options():
    env = NavigationEnv("maze", start="nav_4", goal="near")
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["pose"], [253, 23, math.pi / 2])
    assert env.goal == (245.0, 305.0)
    _, info = env.reset(options={"start": (40.0, 40.0, 0.0), "goal": (140.0, 155.0)})
    np.testing.assert_allclose(info["pose"], [40, 40, 0])
    assert info["goal_distance"] == pytest.approx(math.hypot(100, 115))
    _, info = env.reset(options={"start": "nav_1"})  # the override lasts one episode
    assert env.goal == (245.0, 305.0)
    np.testing.assert_allclose(info["pose"], [25, 327, -math.pi / 2])
    assert NavigationEnv("maze").goal is None and NavigationEnv("maze")._goal_spec == (140.0, 155.0)


def test_random_starts_are_seeded_collision_free_and_clear():
    env = AvoidanceEnv("complex")
    poses = []
    for seed in range(30):
        _, info = env.reset(seed=seed)
        x, y, theta = info["pose"]
        assert not env.body.collides(env.space, x, y, theta)
        assert env.world.clearance(x, y, env.space) >= env.body.circumradius + env.safe_distance
        poses.append(tuple(info["pose"]))
    assert len(set(poses)) == 30
    assert AvoidanceEnv("complex").reset(seed=5)[1]["pose"].tolist() == list(poses[5])


def test_same_seed_same_rollout_different_seed_different_start():
    def rollout(seed):
        env = gym.make("RNQL/Navigation-v0", world="complex")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(200):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            out.append(np.r_[obs, reward])
            if terminated or truncated:
                obs, _ = env.reset()
                out.append(obs)
        return np.concatenate(out)

    np.testing.assert_array_equal(rollout(11), rollout(11))
    assert not np.array_equal(rollout(11)[:7], rollout(12)[:7])


@pytest.mark.parametrize("action", [5, -1, 1.5, "left", [0, 1], np.array([2.0]), True])
def test_invalid_discrete_action_raises(action):
    env = AvoidanceEnv("open", start="train")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action .* Discrete\(5\)"):
        env.step(action)


def test_valid_discrete_action_types():
    env = AvoidanceEnv("open", start="train")
    env.reset(seed=0)
    for action in (2, np.int64(2), np.array(2), np.array([2])):
        env.step(action)


def test_continuous_action_is_normalised_wheel_speeds():
    env = AvoidanceEnv("open", start=(100.0, 100.0, 0.0), continuous=True)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    env.reset(seed=0)
    # The wheel speeds of the +30 degree action, as fractions of max_wheel_speed.
    w_left, w_right = env.drive.wheel_speeds(2.0, math.radians(30))
    assert env.max_wheel_speed == pytest.approx(w_right)
    _, _, _, _, info = env.step(np.array([w_left / env.max_wheel_speed, 1.0], dtype=np.float32))
    discrete = AvoidanceEnv("open", start=(100.0, 100.0, 0.0))
    discrete.reset(seed=0)
    _, _, _, _, expected = discrete.step(4)
    np.testing.assert_allclose(info["pose"], expected["pose"], atol=1e-6)
    for bad in ([1.0], [np.nan, 0.0], "fast"):
        with pytest.raises(ValueError, match="invalid action"):
            env.step(bad)


def test_internal_max_episode_steps_truncates_without_wrappers():
    env = AvoidanceEnv("open", start="test_3", max_episode_steps=3)
    env.reset(seed=0)
    flags = [env.step(1)[3] for _ in range(3)]
    assert flags == [False, False, True]


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"world": 3}, "world must be"),
        ({"world": "atlantis"}, "unknown world"),
        ({"start": "nowhere"}, "no start 'nowhere'"),
        ({"start": (1.0, 1.0, 0.0)}, "touches an obstacle or a wall"),
        ({"start": (1.0, 2.0)}, "start must be"),
        ({"goal": "nowhere"}, "no goal"),
        ({"goal": (500.0, 1.0)}, "outside"),
        ({"goal": (95.0, 100.0)}, "inside an obstacle"),
        ({"num_sensors": 0}, "num_sensors"),
        ({"num_sensors": 3, "sensor_angles": [0, 10]}, "disagrees"),
        ({"sensor_angles": [0, 400]}, "sensor_angles"),
        ({"sensor_range": -1}, "sensor_range"),
        ({"sensor_beam_radius": -1}, "sensor_beam_radius"),
        ({"speed": 0}, "speed"),
        ({"speed": 10}, "speed must be at most"),
        ({"actions": []}, "actions"),
        ({"actions": [0, 120]}, "actions"),
        ({"safe_distance": -3}, "safe_distance"),
        ({"continuous": "yes"}, "continuous"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"repulsive_mode": "both"}, "repulsive_mode"),
        ({"goal_radius": 0}, "goal_radius"),
        ({"max_wheel_speed": -2}, "max_wheel_speed"),
    ],
)
def test_invalid_options_raise_clear_errors(kwargs, words):
    with pytest.raises((ValueError, TypeError, KeyError), match=words):
        AvoidanceEnv(**{"world": "simple", **kwargs})


def test_goal_tasks_need_a_goal():
    world = World(name="bare", width=100, height=100)
    with pytest.raises(ValueError, match="no goals"):
        NavigationEnv(world)
    env = AvoidanceEnv(world)
    _, info = env.reset(seed=0)
    assert math.isnan(info["goal_distance"])


def test_bad_reset_options_raise():
    env = AvoidanceEnv("simple")
    with pytest.raises(ValueError, match="'start' and 'goal' only"):
        env.reset(options={"pose": (1, 2, 3)})


def test_rgb_array_frames():
    env = gym.make("RNQL/Navigation-v0", world="maze", start="nav_3", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    env.step(2)
    second = env.render()
    assert first.dtype == np.uint8 and first.shape == (700, 540, 3)
    assert not np.array_equal(first, second)
    assert (first == (220, 30, 30)).all(axis=-1).any()  # the goal is drawn


def test_plot_trajectory_from_infos_and_arrays():
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    env = NavigationEnv("simple", start="nav_1")
    _, info = env.reset(seed=0)
    infos = [info] + [env.step(2)[4] for _ in range(10)]
    ax = rnql_envs.plot_trajectory(env.world, infos, goal=env.goal, title="simple")
    assert ax.get_title() == "simple"
    line = [ln for ln in ax.get_lines() if ln.get_label() == "trajectory"][0]
    np.testing.assert_allclose(line.get_xdata(), [i["pose"][0] for i in infos])
    ax = rnql_envs.plot_trajectory("maze", np.array([[10.0, 20.0], [12.0, 20.0]]), start=(10, 20, 0))
    assert ax is not None
    with pytest.raises(ValueError, match="trajectory must have shape"):
        rnql_envs.plot_trajectory("maze", [1.0, 2.0])


def test_stable_baselines3_dqn_runs_unchanged():
    sb3 = pytest.importorskip("stable_baselines3")
    env = gym.make("RNQL/Avoidance-v0")
    model = sb3.DQN("MlpPolicy", env, learning_starts=50, buffer_size=1000, seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=300)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))


@pytest.mark.parametrize("env_id", IDS)
def test_step_without_info_is_step_less_its_info(env_id):
    """Two envs with one seed, one stepped with step(), one with step_without_info(): the same
    observations, rewards, ends, poses and errors."""
    a, b = gym.make(env_id).unwrapped, gym.make(env_id).unwrapped
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    actions = np.random.default_rng(2).integers(0, a.action_space.n, 400)
    ends = 0
    for act in actions:
        oa, ra, ta, ua, _ = a.step(int(act))
        ob, rb, tb, ub = b.step_without_info(int(act))
        assert np.array_equal(oa, ob) and oa.dtype == ob.dtype and (ra, ta, ua) == (rb, tb, ub) and a.pose == b.pose
        if ta or ua:
            ends += 1
            with pytest.raises(gym.error.ResetNeeded):
                b.step_without_info(0)
            oa, _ = a.reset()
            ob, _ = b.reset()
    assert ends >= 1
