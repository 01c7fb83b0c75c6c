"""The greedy tests of a trained trial (:mod:`~torchrl_rnql.experiments.protocol`) and their compact trajectories.

Every test record keeps the run's compact trajectory, ``track``: the positions that the stop rule's
:class:`~torchrl_rnql.experiments.behaviours.StallDetector` sampled (whole map units), thinned to one
every :data:`TRACK_EVERY` steps for an avoidance run (up to 50,000 steps) and kept every
:data:`SHORT_TRACK_EVERY` steps for the short goal-seeking and navigation runs, so that a "converged"
module can be looked at afterwards (docs/experiments.md, "The stop rules").
"""
from __future__ import annotations

from typing import Optional

__all__ = ["SHORT_TRACK_EVERY", "TRACK_EVERY", "compact_track", "compact_tracks", "greedy_tests", "run_record"]

TRACK_EVERY = 500
"""steps between two points of an avoidance record's ``track`` (about 200 characters per 10,000 steps)"""

SHORT_TRACK_EVERY = 50
"""steps between two points of a goal-seeking or navigation record's ``track`` (runs of at most a few
thousand steps: every sample of the stop rule)"""


def compact_track(track: Optional[list], sample_every: Optional[int] = None, every: int = TRACK_EVERY) -> list:
    """``track`` (a :class:`StallDetector`'s samples, one every ``sample_every`` steps: by default
    the rule's) thinned to the points at multiples of ``every`` steps; [] for None."""
    from torchrl_rnql.experiments.behaviours import StallDetector

    sample = StallDetector().sample_every if sample_every is None else sample_every
    if every % sample:
        raise ValueError(f"compact_track: every={every} is not a multiple of sample_every={sample}")
    k = every // sample
    return [list(p) for p in (track or [])[k - 1::k]]


def run_record(rollout, every: int) -> dict:
    """How a greedy run ended, as the records keep it: ``steps``, ``collision``, ``stalled`` (a stall or an
    orbit; ``orbit`` where the orbit test fired) and ``track`` (:func:`compact_track` every ``every`` steps)."""
    orbit = {"orbit": True} if rollout.ending == "orbit" else {}
    return dict(steps=rollout.steps, collision=rollout.outcome == "collision", stalled=rollout.outcome == "stall",
                **orbit, track=compact_track(rollout.track, every=every))


def compact_tracks(tracks: Optional[dict], kind: str = "avoidance") -> dict:
    """:func:`compact_track` of each run of a check of task ``kind`` (``{start: track}``)."""
    every = TRACK_EVERY if kind == "avoidance" else SHORT_TRACK_EVERY
    return {start: compact_track(track, every=every) for start, track in (tracks or {}).items()}


def greedy_tests(kind: str, net, cfg, proto, *, passed_check: bool = False,
                 check_tracks: Optional[dict] = None) -> dict:
    """The frozen greedy policy of ``net`` from every test start (the lean numpy path), for the
    protocol ``proto``.

    Each record has ``steps``, ``collision``, ``stalled`` (the run ended by the stall rule, a stall
    or an orbit), ``track`` (:func:`compact_track`: every :data:`TRACK_EVERY` steps for avoidance,
    :data:`SHORT_TRACK_EVERY` for goal seeking) and, where the orbit test ended it, ``orbit``; goal
    seeking's also ``reached``.

    ``passed_check``: the module's last stop-rule check passed (a converged avoidance trial). That
    check's runs were the tests "<world>/<start>" of the training world for each of its starts
    (``cfg.check_starts``: all four, or nav_1): the same deterministic runs (a named start, no
    noise) of the same frozen policy, with the same cap and stall rule, so they are not run again;
    their records are what the check saw, ``success_steps`` steps without a collision or a stall,
    with the check's tracks ``check_tracks`` (``{start: compact track}``, the trial record's).
    """
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.behaviours import TASKS, make_check_env
    from torchrl_rnql.experiments.protocol import AVOIDANCE_TEST_WORLDS, GOAL_TEST_STARTS, NAV_STARTS

    task = TASKS[kind]
    policy = GreedyQPolicy(net)
    env_kwargs = task.env_options(cfg)
    every = TRACK_EVERY if kind == "avoidance" else SHORT_TRACK_EVERY

    tests = {}
    if kind == "avoidance":
        same_cap = cfg.success_steps == proto.success_steps
        world0 = cfg.world or task.default_world
        checked = {(world0, s) for s in task.check_starts(cfg.check_starts)} if passed_check and same_cap else set()
        runs = [(world, start) for world in AVOIDANCE_TEST_WORLDS for start in NAV_STARTS if (world, start) not in checked]
        ended = task.greedy_runs([make_check_env(task, w, start=s, **env_kwargs) for w, s in runs], policy,
                                 proto.success_steps)
        done = dict(zip(runs, ended))
        for world in AVOIDANCE_TEST_WORLDS:
            for start in NAV_STARTS:
                if (world, start) in checked:
                    tests[f"{world}/{start}"] = dict(steps=proto.success_steps, collision=False, stalled=False,
                                                     track=(check_tracks or {}).get(start, []))
                else:
                    tests[f"{world}/{start}"] = run_record(done[(world, start)], every)
    else:
        starts = ["train", *GOAL_TEST_STARTS]
        ended = task.greedy_runs([make_check_env(task, "open", start=s, **env_kwargs) for s in starts], policy,
                                 proto.goal_check_steps)
        for start, r in zip(starts, ended):
            tests[start] = dict(run_record(r, every), reached=task.succeeded(r, cfg))
    return tests

