"""The avoidance stop rule's orbit test (StallDetector; docs/experiments.md, "The stop rules")."""
import math

import numpy as np
import pytest

from torchrl_rnql.evaluation import GreedyQPolicy, greedy_rollout, lockstep_rollouts
from torchrl_rnql.experiments.behaviours import AVOIDANCE, OpenLoop, StallDetector, orbit_spread
from torchrl_rnql.experiments.checkpoints import load_module, shipped_checkpoint
from torchrl_rnql.experiments.config import make_config
from torchrl_rnql.experiments.greedy_tests import TRACK_EVERY, compact_track

ORBIT = (1, 1, 2, 1, 2)  # turns -15, -15, 0, -15, 0 degrees: a loop about 25 x 25 units (issue 23)


def _check(policy, check_starts="all", success_steps=50_000):
    cfg = make_config(task="avoidance", success_steps=success_steps, check_starts=check_starts)
    return AVOIDANCE.check(AVOIDANCE.check_env("simple", cfg), policy, cfg)


@pytest.mark.parametrize("turns, ending", [(ORBIT, "orbit"), ((3, 3, 2, 3, 2), "orbit"), ((1, 2), "stall"), ((1, 2, 2), "orbit"),
                                           ((0,), "stall"), ((4,), "stall"), ((1,), "stall"), ((3,), "stall")])
def test_spins_circles_and_orbits_fail_the_avoidance_stop_rule(turns, ending):
    """Each of these open-loop policies survives 50,000 steps from some simple-world starts without a
    collision (scripts/orbit_rule_table.py); from every start the rule ends it as a stall (the
    100-step test) or an orbit (within 1050 steps), unless it collides first."""
    assert not _check(OpenLoop(turns)).passed
    cfg = make_config(task="avoidance", success_steps=50_000)
    runs = AVOIDANCE.greedy_runs(AVOIDANCE.check_env("simple", cfg), OpenLoop(turns), 50_000,
                                 options=[{"start": s} for s in AVOIDANCE.check_starts()])
    ended = [r for r in runs if not r.info["collision"]]
    assert ended and all(r.outcome == "stall" and r.ending == ending for r in ended)
    assert all(r.steps == (1050 if ending == "orbit" else 101) for r in ended)


def test_the_orbit_passes_the_stall_test_alone():
    """The issue's finding: with the orbit test off, the open-loop orbit survives the whole check."""
    cfg = make_config(task="avoidance", success_steps=5_000)
    runs = lockstep_rollouts(AVOIDANCE.check_env("simple", cfg), OpenLoop(ORBIT), max_steps=5_000,
                             options=[{"start": s} for s in AVOIDANCE.check_starts()],
                             untils=[StallDetector(orbit_window=0) for _ in range(4)])
    assert [r.outcome for r in runs] == ["cap"] * 4
    assert all(orbit_spread(r.track) < 15 for r in runs)  # radius of gyration 13 units


def test_the_orbit_test_is_the_same_on_the_c_and_the_python_paths():
    """The C lockstep path samples the positions the per-step detector samples: the same ending,
    step and track as greedy_rollout's."""
    cfg = make_config(task="avoidance", success_steps=3_000)
    c = AVOIDANCE.greedy_runs(AVOIDANCE.check_env("simple", cfg)[:1], OpenLoop(ORBIT), 3_000,
                              options=[{"start": "nav_3"}])[0]
    alone = greedy_rollout(AVOIDANCE.check_env("simple", cfg)[0], OpenLoop(ORBIT), max_steps=3_000,
                           options={"start": "nav_3"}, until=StallDetector())
    assert (c.steps, c.ending, c.track, c.total_reward) == (alone.steps, alone.ending, alone.track, alone.total_reward)
    assert c.ending == "orbit" and len(c.track) == 21


def test_a_shipped_module_still_passes_from_nav_1():
    """The shipped BPQL avoidance module wanders all of simple from nav_1 (radius of gyration over
    160 units): it passes the paper's one-start check under the orbit test, 50,000 steps."""
    net, _ = load_module(shipped_checkpoint("avoidance", "bpql"), task="avoidance")
    check = _check(GreedyQPolicy(net), check_starts="first")
    assert check.passed and check.first.steps == 50_000 and check.first.ending is None
    track = check.first.track
    assert len(track) == 1000 and min(orbit_spread(track[i:i + 21]) for i in range(len(track) - 20)) > 100


def test_orbit_spread_and_compact_track():
    assert orbit_spread([[0, 0], [2, 0]]) == 1.0
    assert math.isclose(orbit_spread([[10 * math.cos(a), 10 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 48, endpoint=False)]), 10.0)
    track = [[i, -i] for i in range(1, 21)]  # samples at steps 50, 100, ..., 1000
    assert compact_track(track) == [[i, -i] for i in range(TRACK_EVERY // 50, 21, TRACK_EVERY // 50)]
    assert compact_track(None) == []
    with pytest.raises(ValueError, match="no points"):
        orbit_spread([])


@pytest.mark.parametrize("kwargs, match", [
    (dict(window=0), "window must be an int >= 1"), (dict(sample_every=0), "sample_every"),
    (dict(orbit_window=1010), "orbit_window must be 0 or a multiple"), (dict(orbit_window=50), "orbit_window"),
    (dict(min_spread=-1.0), "min_spread must be a finite number"), (dict(min_spread=math.nan), "min_spread"),
    (dict(min_displacement=math.inf), "min_displacement"), (dict(orbit_window=True), "orbit_window"),
])
def test_bad_rule_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StallDetector(**kwargs)
