"""The avoidance step in C (rnql_envs._core, through rnql_envs._fast) against the Python step: bit for bit.

The extension is optional for users but required here: without it these tests fail (a broken build
must not pass as a skipped one), unless ``RNQL_NO_C_EXTENSION=1`` says that this machine has no C
compiler on purpose (docs/worlds.md, "The avoidance step in C").
"""
from __future__ import annotations

import math
import pickle
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

import rnql_envs
from rnql_envs import _fast, vector
from torchrl_rnql import OSELMQNet
from torchrl_rnql import evaluation
from torchrl_rnql.evaluation import GreedyQPolicy, lockstep_rollouts
from torchrl_rnql.experiments.batched_training import train_batch
from torchrl_rnql.experiments.behaviours import AVOIDANCE, StallDetector, make_check_env
from torchrl_rnql.experiments.checkpoints import load_module, shipped_checkpoint
from torchrl_rnql.experiments.config import make_config
from torchrl_rnql.vector_env import SeededVectorEnv

if _fast._core is None and os.environ.get("RNQL_NO_C_EXTENSION", "") not in ("", "0"):
    pytest.skip("RNQL_NO_C_EXTENSION is set and rnql_envs._core is not built", allow_module_level=True)

OPTIONS = [
    dict(),
    dict(sensor_beam_radius=1.5),
    dict(repulsive_mode="difference", forward_reward=0.3),
    dict(max_episode_steps=37, repulsive_gain=0.0),
    dict(num_sensors=7, actions=(-45, -10, 0, 10, 45, 90), speed=3.0, sensor_range=60.0, influence_distance=25.0),
]


def _state(env):
    return (env.pose, env.steps, env._fractions, env._potential, env._turn_fraction, env._reset_needed,
            None if math.isnan(env._distance) else env._distance)


def test_the_extension_is_built_and_agrees():
    # the README's install builds it (a C compiler is there); a build without it steps in Python
    assert _fast._core is not None, ("rnql_envs._core is not built: build it (pip install -e . with a C compiler) "
                                     "or set RNQL_NO_C_EXTENSION=1 to skip these tests on purpose")
    assert _fast.available()
    assert _fast._compare(rnql_envs.AvoidanceEnv("simple"), steps=2000) is None


def test_an_environment_variable_turns_it_off():
    code = "from rnql_envs import _fast; print(_fast.available())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "RNQL_PYTHON_STEP": "1"}).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("world", ["simple", "complex", "maze"])
@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: ",".join(o) or "defaults")
def test_c_step_equals_python_step(world, options):
    env = rnql_envs.AvoidanceEnv(world, **options)
    twin = rnql_envs.AvoidanceEnv(world, **options)
    core = _fast.core_for(twin)
    assert core is not None
    rng = np.random.default_rng(7)
    n = len(twin.sensor)
    obs, reward, flags = np.empty((1, n), np.float32), np.empty(1), np.zeros(1, np.uint8)
    total, episodes = 0.0, 0
    env.reset(seed=3)
    twin.reset(seed=3)
    _fast.load(core, twin)
    for _ in range(3000):
        # mostly straight ahead, so that episodes last (random turns alone collide within tens of steps)
        action = int(rng.integers(0, env.action_space.n)) if rng.random() < 0.3 else env.action_space.n // 2
        o, r, terminated, truncated, _ = env.step(action)
        total += r
        assert _fast._core.advance([core], np.array([action], dtype=np.int64), obs, reward, flags) == int(flags[0] != 0)
        assert np.array_equal(o, obs[0]) and r == reward[0]
        assert (terminated, truncated) == (bool(flags[0] & _fast._core.TERMINATED), bool(flags[0] & _fast._core.TRUNCATED))
        if terminated or truncated:
            assert _fast.store(core, twin, terminated, truncated) == total
            assert _state(twin) == _state(env)
            episodes += 1
            total = 0.0
            env.reset()
            twin.reset()
            _fast.load(core, twin)
    assert episodes >= 5
    _fast.store(core, twin)
    assert _state(twin) == _state(env)


def test_bad_input_is_refused_and_changes_nothing():
    env = rnql_envs.AvoidanceEnv("simple")
    env.reset(seed=0)
    core = _fast.core_for(env)
    _fast.load(core, env)
    before = core.state()
    obs, reward, flags = np.empty((2, 5), np.float32), np.empty(2), np.zeros(2, np.uint8)
    with pytest.raises(ValueError, match="action 5 of core 1"):
        _fast._core.advance([core, core], np.array([0, 5], dtype=np.int64), obs, reward, flags)
    with pytest.raises(ValueError, match="int64"):
        _fast._core.advance([core], np.array([0], dtype=np.int32), obs[:1], reward[:1], flags[:1])
    with pytest.raises(ValueError, match="shape"):
        _fast._core.advance([core], np.array([0], dtype=np.int64), np.empty((1, 4), np.float32), reward[:1], flags[:1])
    with pytest.raises(TypeError, match="not a Core"):
        _fast._core.advance([object()], np.array([0], dtype=np.int64), obs[:1], reward[:1], flags[:1])
    with pytest.raises(TypeError, match="writable"):
        ro = np.empty((1, 5), np.float32)
        ro.flags.writeable = False
        _fast._core.advance([core], np.array([0], dtype=np.int64), ro, reward[:1], flags[:1])
    assert core.state() == before
    with pytest.raises(RuntimeError, match="no running episode"):
        _fast.load(core, rnql_envs.AvoidanceEnv("simple"))


def test_a_vector_env_with_cores_pickles_and_steps_on_alike():
    env = SeededVectorEnv("RNQL/Avoidance-v0", [0, 1, 2])
    td = env.reset()
    for _ in range(5):
        td["action"] = torch.tensor([2, 2, 1])
        _, td = env.step_and_maybe_reset(td)
    twin = pickle.loads(pickle.dumps(env))
    assert twin._vec.compiled and twin._vec._cores[0] is not env._vec._cores[0]
    for _ in range(200):
        td["action"] = torch.tensor([2, 0, 4])
        same_input = td.clone()
        a, td = env.step_and_maybe_reset(td)
        b, _ = twin.step_and_maybe_reset(same_input)
        assert (a == b).all()
    assert [_state(e) for e in twin.envs] == [_state(e) for e in env.envs]


def test_a_vector_env_leaves_its_envs_as_the_python_step_does(monkeypatch):
    def make():  # its own truncation after 30 steps, which the envs do not know of
        return SeededVectorEnv("RNQL/Avoidance-v0", [0, 1, 2], max_episode_steps=30)

    fast = make()
    with monkeypatch.context() as m:
        m.setattr(_fast, "core_for", lambda env: None)
        slow = make()
    assert fast._vec.compiled and not slow._vec.compiled
    td_fast, td_slow = fast.reset(), slow.reset()
    for t in range(120):
        action = torch.tensor([2, (t // 3) % 5, 4])
        td_fast["action"], td_slow["action"] = action, action.clone()
        a, b = fast.step(td_fast), slow.step(td_slow)
        assert (a == b).all()
        assert [_state(e) for e in fast.envs] == [_state(e) for e in slow.envs], t  # before the resets
        td_fast, td_slow = fast.maybe_reset(step_mdp(a)), slow.maybe_reset(step_mdp(b))


def test_envs_it_does_not_apply_to():
    assert _fast.core_for(rnql_envs.AvoidanceEnv("simple", continuous=True)) is None
    assert _fast.core_for(rnql_envs.AvoidanceEnv("simple", render_mode="rgb_array")) is None
    assert _fast.core_for(rnql_envs.GoalSeekingEnv()) is None

    class Changed(rnql_envs.AvoidanceEnv):
        def _outcome(self, *args):
            return 0.0, False

    assert _fast.core_for(Changed("simple")) is None

    class Other(StallDetector):
        def __call__(self, info):
            return False

    assert Other().stall_rule() is None and StallDetector().stall_rule() == (100, 20.0)


def _policies():
    spin = OSELMQNet(5, 5, 50, seed=0)
    with torch.no_grad():
        spin.beta.zero_()
        spin.beta[:, 4] = 1.0
    nets = [load_module(shipped_checkpoint("avoidance", algo))[0] for algo in ("rnql", "bpql")]
    return [GreedyQPolicy(net) for net in [*nets, spin, OSELMQNet(5, 5, 50, seed=1)]]


def _runs(policy, compiled, max_steps=6000, detector=StallDetector, failed=None):
    cases = [(w, s) for w in ("simple", "complex", "maze") for s in ("nav_1", "nav_2", "nav_3", "nav_4")]
    envs = [make_check_env(AVOIDANCE, w, start=s) for w, s in cases]
    out = lockstep_rollouts(envs, policy, max_steps=max_steps, untils=[detector() for _ in envs], failed=failed,
                            compiled=compiled)
    rows = [None if r is None else (r.steps, r.terminated, r.truncated, r.stopped, r.total_reward, r.outcome,
                                    {k: np.asarray(v).tolist() for k, v in r.info.items()}) for r in out]
    return rows, [_state(e) for e in envs]


@pytest.mark.parametrize("which", range(4))
def test_lockstep_in_c_equals_python(which):
    policy = _policies()[which]
    assert _runs(policy, True) == _runs(policy, False)
    failed = lambda r: r.steps < 3000  # noqa: E731 - the stop rule's early exit
    assert _runs(policy, True, failed=failed) == _runs(policy, False, failed=failed)


def test_the_stall_threshold_is_decided_by_python_hypot(monkeypatch):
    # a robot turning in place moves about the same distance every 100 steps: put the threshold at
    # the smallest of those distances, where C must hand the comparison to math.hypot
    env = make_check_env(AVOIDANCE, "simple", start="nav_1")
    env.reset(options={"start": "nav_1"})
    xy = [env.step(4)[4]["pose"][:2] for _ in range(400)]
    threshold = min(math.hypot(*(xy[t] - xy[t - 100])) for t in range(100, 400))
    calls = []
    real = math.hypot
    monkeypatch.setattr(evaluation.math, "hypot", lambda *a: calls.append(a) or real(*a))
    detector = lambda: StallDetector(min_displacement=threshold)  # noqa: E731
    spin = _policies()[2]
    python = _runs(spin, False, max_steps=400, detector=detector)
    calls.clear()
    assert _runs(spin, True, max_steps=400, detector=detector) == python
    assert calls  # the near-threshold comparisons were Python's


def test_batched_training_learns_the_same_with_and_without_it(tmp_path, monkeypatch):
    cfgs = [make_config(algo="rnql", num_hidden=20, init_samples=50, max_train_steps=400, check_every=10**9,
                        progress=False, tensorboard=False, checkpoint_every=0, seed=s) for s in (0, 1, 2)]
    fast = [r.net.beta.clone() for r in train_batch(cfgs, tmp_path / "c")]
    monkeypatch.setattr(_fast, "core_for", lambda env: None)
    slow = [r.net.beta.clone() for r in train_batch(cfgs, tmp_path / "py")]
    assert all(torch.equal(a, b) for a, b in zip(fast, slow))


@pytest.mark.parametrize("world", ["simple", "maze"])
@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: ",".join(o) or "defaults")
def test_the_self_check_runs_for_every_configuration_served(world, options, monkeypatch):
    monkeypatch.setattr(_fast, "_CHECKED", {})
    envs = vector.AvoidanceVectorEnv(2, world=world, **options)
    assert envs.compiled and list(_fast._CHECKED.values()) == [True]
    assert next(iter(_fast._CHECKED)) == _fast.config_key(envs.envs[0])
    vector.AvoidanceVectorEnv(3, world=world, **options)  # checked once per configuration and process
    assert len(_fast._CHECKED) == 1


def _edited_reward(monkeypatch):
    real = rnql_envs.tasks.avoidance_reward
    monkeypatch.setattr(rnql_envs.tasks, "avoidance_reward", lambda *a, **k: real(*a, **k) * (1 + 1e-12))


def _edited_sensor(monkeypatch):
    real = rnql_envs.RangeSensor.read_fractions
    monkeypatch.setattr(rnql_envs.RangeSensor, "read_fractions",
                        lambda self, *a: [min(f * 1.001, 1.0) for f in real(self, *a)])


@pytest.mark.parametrize("edit, what", [(_edited_reward, "the reward"), (_edited_sensor, "the observation")])
def test_an_edited_reward_or_sensor_is_caught_loudly(edit, what, monkeypatch):
    monkeypatch.setattr(_fast, "_CHECKED", {})
    edit(monkeypatch)
    with pytest.warns(RuntimeWarning, match=rf"disagrees .* on {what} of step \d+ for "
                                            r"AvoidanceEnv\('complex', sensor_beam_radius=1.5\)"):
        envs = vector.AvoidanceVectorEnv(3, world="complex", sensor_beam_radius=1.5)
    assert not envs.compiled
    single = rnql_envs.AvoidanceEnv("complex", sensor_beam_radius=1.5)  # the edited Python step
    obs, _ = envs.reset(seed=[5, 6, 7])
    assert np.array_equal(obs[0], single.reset(seed=5)[0])
    for _ in range(20):
        obs, reward, *_ = envs.step(np.array([2, 2, 2]))
        o, r, *_ = single.step(2)
        assert np.array_equal(obs[0], o) and reward[0] == r


def test_a_robot_vector_env_in_c_equals_its_python_step_in_every_mode():
    from gymnasium.vector import AutoresetMode

    cases = [(w, s) for w in ("simple", "complex", "maze") for s in ("nav_1", "nav_3")]
    for mode in AutoresetMode:
        pair = [vector.RobotVectorEnv(envs=[rnql_envs.AvoidanceEnv(w, start=s) for w, s in cases], autoreset_mode=mode,
                                      stall_rule=(30, 10.0), max_episode_steps=150, compiled=c) for c in (True, False)]
        assert [v.compiled for v in pair] == [True, False]
        rng = np.random.default_rng(1)
        outs = [v.reset(seed=0)[0] for v in pair]
        assert np.array_equal(*outs)
        for t in range(600):
            actions = np.where(rng.random(len(cases)) < 0.2, rng.integers(0, 5, len(cases)), 2 + (t // 50) % 3)
            a, b = (v.step(actions) for v in pair)
            for x, y in zip(a[:4], b[:4]):
                assert np.array_equal(x, y), (mode, t)
            assert _equal_infos(a[4], b[4]), (mode, t)
            if mode == AutoresetMode.DISABLED and a[2].any() and t % 7 == 0:  # a few copies stay ended a while
                for v in pair:
                    v.reset(options={"reset_mask": a[2] | a[3]})
            assert [_state(e) for e in pair[0].envs] == [_state(e) for e in pair[1].envs], (mode, t)


def _equal_infos(a, b):
    return set(a) == set(b) and all(
        _equal_infos(a[k], b[k]) if isinstance(a[k], dict) else
        all(np.array_equal(x, y) for x, y in zip(a[k], b[k])) if a[k].dtype == object else np.array_equal(a[k], b[k])
        for k in a)


def test_lockstep_rollouts_take_the_c_step(monkeypatch):
    calls = []
    real = _fast._core.advance
    monkeypatch.setattr(_fast._core, "advance", lambda *a: calls.append(len(a[0])) or real(*a))
    _runs(_policies()[0], True, max_steps=50)
    assert calls and calls[0] == 12
