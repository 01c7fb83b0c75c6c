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
callers take the Python step. Its caller in the package is :class:`rnql_envs.vector.RobotVectorEnv`, which
asks :func:`agrees` first: the self-check of each configuration it serves (:func:`config_key`),
warning with :func:`describe` of the configuration where the two steps disagree (docs/worlds.md,
"The avoidance step in C"). docs/performance.md ("Greedy evaluation path") has the figures.
"""
from __future__ import annotations

import inspect
import math
import os
import pickle
import warnings
import weakref

import numpy as np

from .robot import OBSTACLE_FILTER
from .robot_env import DEFAULT_SENSOR_ANGLES, RobotEnv

try:
    from . import _core
except ImportError:  # pragma: no cover - built without a C compiler
    _core = None

__all__ = ["agrees", "available", "config_key", "core_for", "describe", "load", "store"]

_AVAILABLE: bool | None = None
_LAYOUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # World -> repr of its layout (worlds are immutable)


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


def available() -> bool:
    """Whether the C step is built and bound to this pymunk. ``RNQL_PYTHON_STEP=1`` in the
    environment turns it off (for an A/B; spawned workers inherit it). Whether it agrees with the
    Python step is checked per configuration, where it is used (:mod:`rnql_envs.vector`)."""
    global _AVAILABLE
    if _AVAILABLE is None:
        _AVAILABLE = _core is not None and os.environ.get("RNQL_PYTHON_STEP", "") in ("", "0") and _bind()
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


def _constants(env) -> tuple:
    """What a core copies from ``env``, after the pointers: its whole configuration but the world."""
    sensor = env.sensor
    actions = [(v, w, tf) for (v, w), tf in zip(env._action_table, env._turn_fraction_table)]
    return (tuple(OBSTACLE_FILTER), list(sensor._rays), sensor.max_range, sensor.beam_radius,
            float(env.world.width), float(env.world.height), env.drive.dt, actions, env.repulsive_gain,
            env.influence_distance, env.forward_reward, env.repulsive_mode == "difference",
            -1 if env.max_episode_steps is None else env.max_episode_steps)


def config_key(env) -> tuple:
    """A key equal for two envs exactly when their C steps compute the same thing: the core's
    constants, the world's layout and the task class (the self-check of :mod:`rnql_envs.vector`
    runs once per key)."""
    world = env.world
    layout = _LAYOUTS.get(world)
    if layout is None:
        layout = _LAYOUTS[world] = repr((world.width, world.height, world.walls, world.obstacles))
    flt, rays, *numbers, actions, gain, d0, forward, difference, max_steps = _constants(env)
    return (type(env).__qualname__, flt, tuple(rays), *numbers, tuple(actions), gain, d0, forward, difference,
            max_steps, layout)


def _make_core(env):
    return _core.Core(env, _pointer(env.space._space), _pointer(env.body.body._body), _pointer(env.body.shape._shape),
                      *_constants(env))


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


# ------------------------------------------------------------------------------ the self-check
_CHECKED: dict[tuple, bool] = {}
"""config_key -> whether the C step agreed with the Python step on that configuration (this process)."""

def describe(env) -> str:
    """``env``'s task, world and the step options that differ from the defaults, e.g.
    ``"AvoidanceEnv('simple', sensor_beam_radius=1.5)"`` (what the self-check's warning names)."""
    defaults = {name: p.default for name, p in inspect.signature(RobotEnv.__init__).parameters.items()}
    defaults["sensor_angles"] = DEFAULT_SENSOR_ANGLES
    values = {"sensor_angles": env.sensor.angles_deg, "sensor_range": env.sensor_range,
              "sensor_beam_radius": env.sensor.beam_radius, "speed": env.speed, "actions": env.actions_deg,
              "repulsive_gain": env.repulsive_gain, "repulsive_mode": env.repulsive_mode,
              "forward_reward": env.forward_reward, "max_episode_steps": env.max_episode_steps}
    options = [f"{k}={v!r}" for k, v in values.items() if v != defaults[k]]
    if env.influence_distance != env.sensor_range:
        options.append(f"influence_distance={env.influence_distance!r}")
    return f"{type(env).__name__}({', '.join([repr(env.world.name), *options])})"


def agrees(key: tuple, env, steps: int = 400) -> bool:
    """Whether the C step of ``env``'s configuration gives the Python step's values, bit for bit.

    Checked once per configuration (:func:`config_key`) and process: two copies of
    ``env`` each way, mostly straight ahead (so that episodes last and reach the obstacles), with a
    short stall rule and resets, comparing every observation, reward, end and the envs' states. A
    disagreement warns, naming what disagrees and :func:`describe` of the configuration.
    """
    if key not in _CHECKED:
        problem = _compare(env, steps)
        if problem is not None:
            warnings.warn(f"rnql_envs: the C step disagrees with the Python step on {problem} for {describe(env)}; "
                          "these envs take the Python step", RuntimeWarning, stacklevel=4)
        _CHECKED[key] = problem is None
    return _CHECKED[key]


def _compare(env, steps: int) -> str | None:
    from .vector import RobotVectorEnv  # the comparison runs both steps behind the vector env

    if not available():
        raise RuntimeError("the C step is not available (not built, not bound, or RNQL_PYTHON_STEP is set)")

    blob = pickle.dumps(env)
    twins = [[pickle.loads(blob) for _ in range(2)] for _ in range(2)]
    rule = (5, 4.0 * env.speed)
    slow = RobotVectorEnv(envs=twins[0], stall_rule=rule, compiled=False)
    fast = RobotVectorEnv(envs=twins[1], stall_rule=rule, compiled=False)
    fast._cores = [_make_core(twin) for twin in twins[1]]
    for core in fast._cores:
        core.set_stall(*rule)
    rng = np.random.default_rng(0)
    n = env.action_space.n
    for vec in (slow, fast):
        vec.reset(seed=[0, 1])
    what = ("observation", "reward", "terminated", "truncated")
    for t in range(steps):
        actions = np.where(rng.random(2) < 0.3, rng.integers(0, n, 2), n // 2)
        a, b = slow.step(actions), fast.step(actions)
        for name, x, y in zip(what, a, b):
            if not np.array_equal(x, y):
                return f"the {name} of step {t + 1}"
        if not np.array_equal(a[4].get("stalled"), b[4].get("stalled")):
            return f"the stall rule at step {t + 1}"
    for x, y in zip(slow.envs, fast.envs):
        if pickle.dumps(_state(x)) != pickle.dumps(_state(y)):
            return "the state handed back to the env"
    return None


def _state(env) -> tuple:
    return (env.pose, env.steps, env._fractions, env._potential, env._turn_fraction, env._reset_needed, env._distance)
