"""The avoidance step in C (:mod:`rnql_envs._core`) for many environments at once, where it is built.

:func:`core_for` gives an :class:`~rnql_envs.AvoidanceEnv` a ``Core``: its constants and episode
state in C. ``_core.advance(cores, actions, obs, rewards, flags)`` then takes one step of each
core, computing what ``AvoidanceEnv.step`` computes, operation for operation in IEEE double with
the same libm functions and the same Chipmunk calls (pymunk's own, by address), so the poses,
readings, rewards and ends are the Python step's bit for bit (``tests/test_fast_core.py``
compares them). :func:`load` hands an env's running episode to its core, :func:`store` hands it
back, so that the env is left exactly as its own steps would have left it.

The extension is optional: a build without a C compiler, another pymunk build, a continuous or
rendering env, or a subclass that changes the step gets ``None`` from :func:`core_for`, and the
callers take the Python step. docs/performance.md ("Greedy evaluation path") has the figures.
"""
from __future__ import annotations

import math
import os

from .robot import OBSTACLE_FILTER

try:
    from . import _core
except ImportError:  # pragma: no cover - built without a C compiler
    _core = None

__all__ = ["available", "core_for", "cores_for", "load", "store"]

_AVAILABLE: bool | None = None


def _bind() -> bool:
    try:
        from pymunk._chipmunk import ffi, lib
    except ImportError:  # pragma: no cover - another pymunk build
        return False
    names = ("cpSpaceSegmentQueryFirst", "cpSpaceShapeQuery", "cpBodySetPosition", "cpBodySetAngle")
    if not all(hasattr(lib, name) for name in names):  # pragma: no cover
        return False
    _core.bind(*(int(ffi.cast("uintptr_t", ffi.addressof(lib, name))) for name in names))
    return True


def _self_check(steps: int = 300) -> bool:
    """Random actions in two fresh envs, the Python step against the C step: equal bit for bit."""
    import random

    import numpy as np

    from .tasks import AvoidanceEnv

    env, twin = AvoidanceEnv("simple"), AvoidanceEnv("simple")
    core = _make_core(twin)
    rng = random.Random(0)
    obs, reward, flags = np.empty((1, len(twin.sensor)), dtype=np.float32), np.empty(1), np.zeros(1, dtype=np.uint8)
    env.reset(seed=0)
    twin.reset(seed=0)
    load(core, twin)
    for _ in range(steps):
        action = rng.randrange(env.action_space.n)
        o, r, terminated, truncated = env.step_without_info(action)
        _core.advance([core], np.array([action], dtype=np.int64), obs, reward, flags)
        if not (np.array_equal(o, obs[0]) and r == reward[0] and terminated == bool(flags[0] & _core.TERMINATED)
                and truncated == bool(flags[0] & _core.TRUNCATED)):
            return False
        if terminated or truncated:
            env.reset()
            twin.reset()
            load(core, twin)
    return True


def available() -> bool:
    """Whether the C step is built, bound to this pymunk and agrees with the Python step (checked
    once per process on a few hundred random steps; a disagreement warns and turns it off).
    ``RNQL_PYTHON_STEP=1`` in the environment turns it off (for an A/B; spawned workers inherit it)."""
    global _AVAILABLE
    if _AVAILABLE is None:
        _AVAILABLE = _core is not None and os.environ.get("RNQL_PYTHON_STEP", "") in ("", "0") and _bind()
        if _AVAILABLE and not _self_check():  # pragma: no cover - a build that rounds differently
            import warnings

            warnings.warn("rnql_envs._core disagrees with the Python step on this build; using the Python step",
                          RuntimeWarning, stacklevel=2)
            _AVAILABLE = False
    return _AVAILABLE


def _pointer(cdata) -> int:
    from pymunk._chipmunk import ffi

    return int(ffi.cast("uintptr_t", cdata))


def core_for(env):
    """A ``Core`` for ``env`` (the unwrapped env), or None where the C step does not apply to it."""
    from .robot_env import RobotEnv
    from .tasks import AvoidanceEnv

    if not (isinstance(env, AvoidanceEnv) and available()):
        return None
    cls = type(env)
    if (cls._outcome is not AvoidanceEnv._outcome or cls._observe is not AvoidanceEnv._observe
            or cls._advance is not RobotEnv._advance or cls._collides is not RobotEnv._collides
            or env.continuous or env.render_mode is not None or not hasattr(env.space, "_space")):
        return None
    queries = env.sensor._queries
    if queries is not None and not queries.fast:
        return None  # the env was told to use pymunk's public queries: keep its own step
    return _make_core(env)


def cores_for(envs):
    """A ``Core`` for each of ``envs``, or None unless the C step applies to every one of them."""
    cores = [core_for(env) for env in envs]
    return cores if cores and all(core is not None for core in cores) else None


def _make_core(env):
    sensor = env.sensor
    actions = [(v, w, tf) for (v, w), tf in zip(env._action_table, env._turn_fraction_table)]
    return _core.Core(
        env, _pointer(env.space._space), _pointer(env.body.body._body), _pointer(env.body.shape._shape),
        tuple(OBSTACLE_FILTER), list(sensor._rays), sensor.max_range, sensor.beam_radius,
        float(env.world.width), float(env.world.height), env.drive.dt, actions, env.repulsive_gain,
        env.influence_distance, env.forward_reward, env.repulsive_mode == "difference",
        -1 if env.max_episode_steps is None else env.max_episode_steps)


def _rebuild_core(env, state, window: int, min_displacement: float):
    """Unpickling a core: a new one for the unpickled ``env``, with the pickled ``state``."""
    core = _make_core(env)
    core.set_stall(window, min_displacement)  # an empty stall window
    core.load(*state)
    return core


def load(core, env) -> None:
    """Hand ``env``'s running episode (after ``reset``) to ``core``; its reward total starts at 0."""
    if env._reset_needed is not None:
        raise RuntimeError(f"load: the env has no running episode ({env._reset_needed})")
    core.load(*env.pose, env.steps, env._fractions, env._potential, env._turn_fraction)


def store(core, env, terminated: bool = False, truncated: bool = False) -> float:
    """Hand ``core``'s episode back to ``env``, as ``env.step`` would have left it after the same
    steps (``terminated``/``truncated``: how the last one ended); the core's reward total."""
    x, y, theta, steps, fractions, potential, turn_fraction, total = core.state()
    env.pose = (x, y, theta)
    env.steps = steps
    env._fractions = fractions
    env._potential = potential
    env._turn_fraction = turn_fraction
    if env.goal is not None:
        env._distance = math.hypot(env.goal[0] - x, env.goal[1] - y)
    env._end_episode(terminated, truncated, collided=terminated)
    return total
