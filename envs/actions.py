"""Checking the actions of the robot tasks: :class:`InvalidActionError` and the two parsers.

:meth:`RobotEnv.step <rnql_envs.robot_env.RobotEnv.step>` parses its action with
:func:`discrete_action` or :func:`wheel_action` before anything changes, so a refused action
leaves the env as it was. docs/worlds.md, "Limits and bad input", lists what is refused.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.error import InvalidAction

__all__ = ["InvalidActionError", "discrete_action", "wheel_action"]


class InvalidActionError(ValueError, InvalidAction):
    """An action outside the action space: a ``ValueError`` and a ``gymnasium.error.InvalidAction``.

    The message shows the action and the space.
    """


def discrete_action(action: Any, space: Any) -> int:
    """The index of a ``Discrete(n)`` action: a Python or numpy integer, or a one-element integer
    array, in ``[0, n)``. Anything else (floats, bools, strings, None, NaN) raises
    :class:`InvalidActionError`."""
    if isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_)):
        index = int(action)
    else:
        try:
            arr = np.asarray(action)
        except Exception:  # e.g. a ragged list
            arr = np.empty(0)
        if arr.size != 1 or arr.dtype.kind not in "iu":
            raise InvalidActionError(f"invalid action {action!r} for {space}: expected an integer in [0, {space.n})")
        index = int(arr.reshape(-1)[0])
    if not 0 <= index < space.n:
        raise InvalidActionError(f"invalid action {action!r} for {space}: expected an integer in [0, {space.n})")
    return index


def wheel_action(action: Any, space: Any) -> tuple[float, float]:
    """``(u_left, u_right)`` of a ``Box(-1, 1, (2,))`` action, each clipped to [-1, 1].

    The action must be 2 finite numbers (a sequence or an array of ints or floats); a wrong shape,
    NaN or infinity, strings (``"0.5"``), bools, complex numbers and None raise
    :class:`InvalidActionError`. Finite values outside the box are clipped, not refused.
    """
    try:
        arr = np.asarray(action)
    except Exception:  # e.g. a ragged list
        arr = np.empty(0)
    if arr.shape != (2,) or arr.dtype.kind not in "iuf" or not np.all(np.isfinite(arr)):
        raise InvalidActionError(f"invalid action {action!r} for {space}: expected 2 finite numbers [u_left, u_right] in [-1, 1]")
    return max(-1.0, min(1.0, float(arr[0]))), max(-1.0, min(1.0, float(arr[1])))
