"""The stop rules (docs/experiments.md, "The stop rules"): the four-start avoidance check, how each
greedy run ended, the learning curve, and the forward-reward option reaching the environment."""
import dataclasses
import inspect

import numpy as np
import pytest
import torch

from torchrl_rnql.evaluation import GreedyQPolicy, greedy_rollout
from rnql_envs.robot_env import RobotEnv
from torchrl_rnql.experiments import batched_training, checkpoints, protocol as P
from torchrl_rnql.experiments.batched_training import train_batch
from torchrl_rnql.experiments.behaviours import AVOIDANCE, GOAL_SEEKING, BehaviourTask, StallDetector
from torchrl_rnql.experiments.checkpoints import load_module, shipped_checkpoint
from torchrl_rnql.experiments.config import ConfigError, make_config
from torchrl_rnql.experiments.training import train

torch.set_num_threads(1)
TINY = dict(num_hidden=10, init_samples=20, max_train_steps=400, check_every=100, success_steps=300, progress=False,
            tensorboard=False)
STRAIGHT, SPIN = 2, 4  # heading changes 0 and +30 degrees


class _Tagged(np.ndarray):
    """An observation that knows the named start its episode began at."""

    start = None


class _TagStarts:
    """An environment whose observations carry the start of their episode (``obs.start``)."""

    def __init__(self, env):
        self.env, self.start = env, None

    def reset(self, seed=None, options=None):
        self.start = (options or {}).get("start")
        obs, info = self.env.reset(seed=seed, options=options)
        return self._tag(obs), info

    def step(self, action):
        obs, *rest = self.env.step(action)
        return (self._tag(obs), *rest)

    def _tag(self, obs):
        obs = np.asarray(obs).view(_Tagged)
        obs.start = self.start
        return obs


def _by_start(envs, policies: dict, default):
    """``(envs tagged with their starts, a greedy policy that acts as policies[start] from that start)``."""
    tagged = [_TagStarts(env) for env in envs]
    return tagged, lambda obs: policies.get(getattr(obs, "start", None), default)(obs)


@pytest.fixture(scope="module")
def shipped():
    net, _ = load_module(shipped_checkpoint("avoidance"), task="avoidance")
    return GreedyQPolicy(net)


# ------------------------------------------------------------------------------------- outcomes
class _Env:
    """A one-dimensional walk: terminal at x = goal (no collision), or at x = -3 (a collision)."""

    def __init__(self, goal=3):
        self.goal = goal

    def reset(self, seed=None, options=None):
        self.x = 0
        return np.zeros(1), {"collision": False, "pose": (0.0, 0.0)}

    def step(self, action):
        self.x += 1 if action else -1
        hit = self.x == -3
        return np.zeros(1), 0.0, hit or self.x == self.goal, False, {"collision": hit, "pose": (float(self.x), 0.0)}


def test_every_greedy_run_says_how_it_ended():
    assert greedy_rollout(_Env(), lambda o: 1, max_steps=10).outcome == "reached"
    assert greedy_rollout(_Env(), lambda o: 0, max_steps=10).outcome == "collision"
    capped = greedy_rollout(_Env(goal=99), lambda o: 1, max_steps=10)
    assert capped.outcome == "cap" and capped.truncated and not capped.stopped
    stalled = greedy_rollout(_Env(goal=99), lambda o: 1, max_steps=10, until=lambda info: info["pose"][0] >= 4)
    assert stalled.outcome == "stall" and stalled.stopped and stalled.terminated and stalled.steps == 4
    # a step that collides is a collision, even where the extra condition would have fired too
    hit = greedy_rollout(_Env(), lambda o: 0, max_steps=10, until=lambda info: info["pose"][0] <= -3)
    assert hit.outcome == "collision" and not hit.stopped


def test_a_spinning_robot_stalls_and_a_straight_one_collides():
    env = AVOIDANCE.check_env("simple", make_config())[0]
    assert AVOIDANCE.greedy(env, lambda o: SPIN, 1000).outcome == "stall"
    straight = AVOIDANCE.greedy(env, lambda o: STRAIGHT, 1000)
    assert straight.outcome == "collision" and straight.info["collision"] and straight.steps < 1000


# ------------------------------------------------------------------------------ the four-start check
def test_the_four_start_check_fails_a_policy_that_fails_from_another_start(shipped):
    """From nav_1 the shipped module survives; from nav_2 it stalls (measured: step 158) and a hand-set
    variant that drives straight from nav_2 collides. Both pass the paper's single-start rule."""
    cfg = make_config(success_steps=300)
    first = dataclasses.replace(cfg, check_starts="first")
    envs = AVOIDANCE.check_env("simple", cfg)
    assert len(envs) == 4 and len(AVOIDANCE.check_env("simple", first)) == 1
    straight_envs, straight = _by_start(envs, {"nav_2": lambda o: STRAIGHT}, shipped)
    for envs_, policy, outcome in ((envs, shipped, "stall"), (straight_envs, straight, "collision")):
        check = AVOIDANCE.check(envs_, policy, cfg)
        # the runs advance in lockstep: the check stops at the step where nav_2 fails
        assert not check.passed and list(check.rollouts) == ["nav_2"]
        failing = check.rollouts["nav_2"]
        assert failing.outcome == outcome and check.first is failing and check.curve_steps == failing.steps < 300
        alone = AVOIDANCE.greedy(envs_[1], policy, 300, options={"start": "nav_2"})  # the same run, alone
        assert (alone.steps, alone.outcome) == (failing.steps, failing.outcome)
        old = AVOIDANCE.check(envs_[:1], policy, first)
        assert old.passed and list(old.rollouts) == ["nav_1"] and old.curve_steps == 300


def test_the_four_start_check_passes_only_when_every_start_survives(shipped):
    cfg = make_config(success_steps=150)  # the shipped module stalls from nav_2 only after 158 steps
    envs = AVOIDANCE.check_env("simple", cfg)
    check = AVOIDANCE.check(envs, shipped, cfg)
    assert check.passed and list(check.rollouts) == ["nav_1", "nav_2", "nav_3", "nav_4"]
    assert all(r.outcome == "cap" and r.steps == 150 for r in check.rollouts.values())
    for start, run in check.rollouts.items():  # each run is the one greedy() gives from its start
        alone = AVOIDANCE.greedy(envs[0], shipped, 150, options={"start": start})
        assert (alone.steps, alone.outcome, alone.total_reward) == (run.steps, run.outcome, run.total_reward)
    spin_envs, spin_last = _by_start(envs, {"nav_4": lambda o: SPIN}, shipped)
    check = AVOIDANCE.check(spin_envs, spin_last, cfg)
    assert not check.passed and list(check.rollouts) == ["nav_4"] and check.rollouts["nav_4"].outcome == "stall"
    spin_first = AVOIDANCE.check(envs, lambda o: SPIN, cfg)  # every start stalls at the same step
    assert not spin_first.passed and spin_first.curve_steps == 101
    with pytest.raises(ValueError, match="expected a list of 4 environments"):
        AVOIDANCE.check(envs[0], shipped, cfg)


def test_goal_seeking_checks_its_training_start_only():
    cfg = make_config(task="goal_seeking", success_steps=50)
    envs = GOAL_SEEKING.check_env("open", cfg)
    check = GOAL_SEEKING.check(envs, lambda o: STRAIGHT, cfg)
    assert list(check.rollouts) == ["train"] and not check.passed
    assert check.curve_steps == 50  # not reached: the cap


def test_check_starts_is_validated_and_a_world_without_the_starts_is_refused():
    with pytest.raises(ConfigError, match="check_starts: expected one of"):
        make_config(check_starts="some")
    with pytest.raises(ConfigError, match="world 'open' has no start"):
        AVOIDANCE.check_env("open", make_config())
    task = dataclasses.replace(AVOIDANCE, check_start="nav_3")
    assert task.check_starts("all") == ("nav_3", "nav_1", "nav_2", "nav_4") and task.check_starts("first") == ("nav_3",)


# ---------------------------------------------------------------------------- training and its curve
def _spy(monkeypatch):
    seen = []
    real = BehaviourTask.check

    def check(self, env, policy, cfg):
        result = real(self, env, policy, cfg)
        seen.append((cfg.check_starts, list(result.rollouts), result.curve_steps, result.passed))
        return result

    monkeypatch.setattr(BehaviourTask, "check", check)
    return seen


@pytest.mark.parametrize("loop, seed", [("train", 2), ("train_batch", 2)])
def test_both_loops_stop_by_the_shared_check_and_record_its_learning_curve(tmp_path, monkeypatch, loop, seed):
    """Seeds whose module passes from nav_1 at some check (then converged by the paper's rule) but
    fails from another start there (measured when this test was written)."""
    seen = _spy(monkeypatch)
    runs = {}
    for mode in ("first", "all"):
        cfg = make_config(**TINY, seed=seed, check_starts=mode)
        runs[mode] = train(cfg, tmp_path / mode) if loop == "train" else train_batch([cfg], tmp_path / mode)[0]
    for mode, result in runs.items():
        curve, checks = result.learning_curve, [c for c in seen if c[0] == mode]
        assert len(curve) == result.checks == len(checks) >= 1
        assert [s for s, _ in curve] == list(range(100, 100 * len(curve) + 1, 100))
        assert [v for _, v in curve] == [c[2] for c in checks]  # each check's worst start's steps
        assert all(1 <= v <= TINY["success_steps"] for _, v in curve)
        assert [c[3] for c in checks] == [False] * (len(checks) - 1) + [result.converged]  # stops at the first pass
    assert all(c[1] == ["nav_1"] for c in seen if c[0] == "first")
    assert any(c[1] != ["nav_1"] for c in seen if c[0] == "all")  # some check failed from another start
    # the check changes nothing the learner sees: the two runs train alike until the first one stops
    n = min(len(runs["first"].learning_curve), len(runs["all"].learning_curve))
    assert all(a <= b for (_, a), (_, b) in zip(runs["all"].learning_curve[:n], runs["first"].learning_curve[:n]))
    assert runs["first"].converged and runs["all"].train_steps > runs["first"].train_steps
    if runs["all"].converged:  # the final module survives from every start
        env = AVOIDANCE.check_env("simple", make_config(**TINY))[0]
        for start in AVOIDANCE.check_starts("all"):
            r = AVOIDANCE.greedy(env, GreedyQPolicy(runs["all"].net), TINY["success_steps"], options={"start": start})
            assert r.outcome == "cap"


def test_the_goal_seeking_curve_is_steps_to_goal_or_the_cap(tmp_path):
    cfg = make_config(**{**TINY, "success_steps": 200}, task="goal_seeking", seed=1)
    result = train(cfg, tmp_path)
    assert result.learning_curve and all(1 <= v <= 200 for _, v in result.learning_curve)
    last = GOAL_SEEKING.greedy(GOAL_SEEKING.check_env("open", cfg)[0], GreedyQPolicy(result.net), 200)
    assert result.converged == (last.outcome == "reached")  # the final module is the last check's
    assert result.learning_curve[-1][1] == (last.steps if result.converged else 200)


# ------------------------------------------------------------------------------------ forward reward
def test_forward_reward_reaches_the_environment_of_training_and_checks(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match="forward_reward: must be >= 0"):
        make_config(forward_reward=-0.1)
    env_default = inspect.signature(RobotEnv.__init__).parameters["forward_reward"].default
    assert make_config().forward_reward == env_default == 0.1  # the environment's default
    rewards = {}
    for f in (0.0, 0.1):
        env = AVOIDANCE.check_env("simple", make_config(forward_reward=f))[0]
        env.reset()
        rewards[f] = env.step(STRAIGHT)[1]
        assert env.forward_reward == f
    assert rewards[0.1] == pytest.approx(rewards[0.0] + 0.1)
    with pytest.raises(ConfigError, match="forward_reward: the environment options give 0.2"):
        AVOIDANCE.env_options(make_config(forward_reward=0.0), {"forward_reward": 0.2})
    assert "forward_reward" not in GOAL_SEEKING.env_options(make_config(task="goal_seeking", forward_reward=0.0))

    made = []
    real_vec = batched_training.SeededVectorEnv
    monkeypatch.setattr(batched_training, "SeededVectorEnv",
                        lambda *a, **kw: made.append(kw) or real_vec(*a, **kw))
    cfg = make_config(**{**TINY, "max_train_steps": 100}, forward_reward=0.0, seed=1)
    a = train(cfg, tmp_path / "a")
    assert [kw["forward_reward"] for kw in made] == [0.0]
    assert load_module(a.checkpoint)[1]["config"]["forward_reward"] == 0.0
    assert not torch.equal(a.net.beta, train(dataclasses.replace(cfg, forward_reward=0.1),
                                             tmp_path / "c").net.beta)  # the reward changed learning


# ------------------------------------------------------------------------------------------ protocol
TINY_PROTO = P.Protocol(trials=1, avoidance_steps=300, goal_steps=300, success_steps=200, goal_check_steps=100,
                        nav_steps=100, check_every=100, num_hidden=10, tuned=False)


@pytest.mark.parametrize("mode", ["all", "first"])
def test_trial_records_carry_the_curve_and_outcomes_and_reuse_exactly_the_checks_runs(tmp_path, monkeypatch, mode):
    trained = P.train_trial_batch("avoidance", "rnql", [2, 3, 4], TINY_PROTO, str(tmp_path),
                                  overrides=dict(check_starts=mode))
    assert any(r["converged"] for r in trained)
    for r in trained:
        assert r["learning_curve"] and all(isinstance(p, list) and len(p) == 2 for p in r["learning_curve"])
        tested = P.evaluate_trial(r, TINY_PROTO, str(tmp_path))
        assert tested == P.evaluate_trial(r, TINY_PROTO, str(tmp_path), rerun_check=True)  # reuse is exact
        assert all(set(t) - {"orbit"} == {"steps", "collision", "stalled", "track"} for t in tested["tests"].values())
        assert all(t.get("orbit", True) and t["stalled"] for t in tested["tests"].values() if "orbit" in t)
        assert not any(t["collision"] and t["stalled"] for t in tested["tests"].values())
        if r["converged"]:
            starts = AVOIDANCE.check_starts(mode)
            for s in starts:
                test = dict(tested["tests"][f"simple/{s}"])
                assert test.pop("track") == [] and test == dict(steps=200, collision=False, stalled=False)
            runs = _count_runs(monkeypatch)
            P.evaluate_trial(r, TINY_PROTO, str(tmp_path))
            assert len(runs) == 12 - len(starts)  # the check's runs are not run again
            real_load = checkpoints.load_module

            def legacy(path, **kw):  # a checkpoint from before check_starts: it was checked from nav_1 only
                net, ckpt = real_load(path, **kw)
                return net, dict(ckpt, config={k: v for k, v in ckpt["config"].items() if k != "check_starts"})

            monkeypatch.setattr(checkpoints, "load_module", legacy)
            runs.clear()
            assert P.evaluate_trial(r, TINY_PROTO, str(tmp_path)) == tested and len(runs) == 11
            monkeypatch.setattr(checkpoints, "load_module", real_load)
    goal = P.evaluate_trial(P.train_trial_batch("goal_seeking", "rnql", [0], TINY_PROTO, str(tmp_path))[0],
                            TINY_PROTO, str(tmp_path))
    assert all(set(t) - {"orbit"} == {"steps", "collision", "stalled", "track", "reached"}
               for t in goal["tests"].values())
    assert goal["learning_curve"]


def _count_runs(monkeypatch) -> list:
    """Record the task of every greedy test run evaluate_trial makes (they run in lockstep)."""
    runs, real = [], BehaviourTask.greedy_runs

    def greedy_runs(self, envs, *args, **kwargs):
        runs.extend([self.name] * len(envs))
        return real(self, envs, *args, **kwargs)

    monkeypatch.setattr(BehaviourTask, "greedy_runs", greedy_runs)
    return runs


def test_stall_detector_is_the_end_condition_of_both_tasks():
    assert AVOIDANCE.make_until is StallDetector and GOAL_SEEKING.make_until is StallDetector


# ----------------------------------------------------------------- goal seeking and navigation stall
def _spinner(kind: str, path):
    """The shipped ``kind`` module with its output weights changed so that its greedy action is SPIN
    everywhere (hidden outputs are sigmoids, in (0, 1)), saved to ``path``."""
    net, meta = load_module(shipped_checkpoint(kind))
    with torch.no_grad():
        net.beta.zero_()
        net.beta[:, SPIN] = 1.0
    checkpoints.save_module(path, net, task=meta["task"], algo=meta["algo"], config=meta["config"])
    return net


def test_a_goal_seeking_run_that_spins_ends_as_a_stall_and_fails_the_stop_rule(tmp_path):
    from torchrl_rnql.experiments.behaviours import OpenLoop, make_check_env, reached_goal, steps_to_goal
    from torchrl_rnql.experiments.greedy_tests import greedy_tests

    r = GOAL_SEEKING.greedy(make_check_env(GOAL_SEEKING, "open"), OpenLoop([SPIN]), 1000)
    assert r.outcome == "stall" and r.ending == "stall" and r.terminated and 100 < r.steps < 1000
    cfg = make_config(**TINY, task="goal_seeking")
    assert not reached_goal(r, cfg) and steps_to_goal(r, cfg) == cfg.success_steps  # terminated, but not the goal
    proto = dataclasses.replace(TINY_PROTO, goal_check_steps=300)
    tests = greedy_tests("goal_seeking", _spinner("goal_seeking", tmp_path / "g.pt"), cfg, proto)
    for start, t in tests.items():
        assert t["stalled"] and not t["reached"] and not t["collision"] and t["steps"] < 300, start
        assert t["track"] and all(len(p) == 2 for p in t["track"]), start  # every 50 steps


def test_navigation_ends_a_spinning_run_as_a_stall_on_both_paths(tmp_path):
    from torchrl_rnql.experiments.navigation import navigate, navigate_lean, verdict

    avoid, goal = _spinner("avoidance", tmp_path / "a.pt"), _spinner("goal_seeking", tmp_path / "g.pt")
    lean, reached = navigate_lean(avoid, goal, "simple", None, "nav_1", max_steps=600, record="pose")
    assert lean.outcome == "stall" and lean.ending == "stall" and not reached and 100 < lean.steps < 600
    assert lean.track is not None
    (run,) = navigate("simple", None, ["nav_1"], avoidance=tmp_path / "a.pt", goal_seeking=tmp_path / "g.pt",
                      max_steps=600)
    assert run.stop == "stall" and verdict(run) == "stall" and not run.success and run.steps == lean.steps
    np.testing.assert_allclose(lean.trajectory, run.trajectory, atol=1e-4)


def test_reproduction_navigation_rows_say_how_each_run_ended(tmp_path):
    rec = dict(algo="rnql", seed=0, checkpoint="a.pt")
    _spinner("avoidance", tmp_path / "a.pt"), _spinner("goal_seeking", tmp_path / "g.pt")
    proto = dataclasses.replace(TINY_PROTO, nav_steps=300)
    rows = P.navigate_trial(dict(rec, checkpoint="a.pt"), dict(rec, checkpoint="g.pt"), proto, str(tmp_path))
    assert len(rows) == len(P.NAV_CASES) * len(P.NAV_STARTS)
    for row in rows:
        assert row["stalled"] and not row["reached"] and not row["collision"] and row["steps"] < 300, row
        assert set(row) - {"orbit"} == {"algo", "seed", "world", "goal", "start", "reached", "collision", "stalled",
                                         "steps", "track"}
