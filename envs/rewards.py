"""The rewards of the three tasks (paper eqs. 32-36) and the repulsive potential they share.

The paper's reward equations are lost from our copy; the forms here are a reconstruction, and the
choices we made on top of it (the default ``"penalty"`` mode, the forward term, the gain) are
explained and measured in docs/worlds.md, "The tasks and their rewards". Distances are map units
(cm); every reward lies in ``[-1, 1]``.
"""

from __future__ import annotations

from typing import Sequence

__all__ = ["repulsive_potential", "avoidance_reward", "goal_seeking_reward", "navigation_reward"]


def repulsive_potential(ranges: Sequence[float], influence_distance: float, gain: float) -> float:
    """Repulsive potential of the range readings (paper eqs. 32-36, reconstructed).

    ``U_rep = sum over sensors with d_i < d0 of 0.5 * k * (1/d_i - 1/d0)^2``, with ``d_i`` in map
    units, ``d0 = influence_distance`` and ``k = gain``. A reading of 0 (touching) counts as a
    small positive distance so that ``U_rep`` stays finite.
    """
    inv_d0 = 1.0 / influence_distance
    total = 0.0
    for d in ranges:
        if d < influence_distance:
            diff = 1.0 / max(d, 1e-3) - inv_d0
            total += diff * diff
    return 0.5 * gain * total


def avoidance_reward(
    potential_before: float,
    potential_after: float,
    collided: bool,
    *,
    mode: str = "penalty",
    turn_fraction: float = 0.0,
    forward_reward: float = 0.0,
) -> float:
    """Avoidance reward (paper eqs. 32-36, reconstructed): -1 on collision, else a repulsive term
    plus a reward for moving ahead, clipped to ``[-1, 1]``.

    With ``f = forward_reward`` and ``turn_fraction = |omega| / omega_max`` of the step, in [0, 1]:
    ``mode="penalty"`` (default) gives ``clip(f (1 - turn_fraction) - min(U_rep(t+1), 1), -1, 1)``
    and ``mode="difference"`` gives ``clip(f (1 - turn_fraction) + U_rep(t) - U_rep(t+1), -1, 1)``.
    Why the penalty is the default and why the forward term exists: docs/worlds.md, "The tasks and
    their rewards".
    """
    if collided:
        return -1.0
    ahead = forward_reward * (1.0 - turn_fraction)
    if mode == "penalty":
        return max(-1.0, min(1.0, ahead - min(potential_after, 1.0)))
    return max(-1.0, min(1.0, ahead + potential_before - potential_after))


def goal_seeking_reward(distance_before: float, distance_after: float, speed: float, reached: bool) -> float:
    """Goal-seeking reward (paper eqs. 32-36, reconstructed): +1 at the goal, else the attractive term.

    ``(d_g(t) - d_g(t+1)) / v``, the attractive-potential difference scaled by the forward speed
    ``v`` (map units per step), so that it lies in ``[-1, 1]`` (clipped for safety).
    """
    if reached:
        return 1.0
    return max(-1.0, min(1.0, (distance_before - distance_after) / speed))


def navigation_reward(
    distance_before: float,
    distance_after: float,
    speed: float,
    potential_before: float,
    potential_after: float,
    *,
    reached: bool,
    collided: bool,
    mode: str = "penalty",
) -> float:
    """Combined navigation reward (our decision, not the paper's): +1 at the goal, -1 on collision, else the sum of the
    goal-seeking and avoidance terms, clipped to ``[-1, 1]``.

    The paper trains the two modules apart and never rewards the combined task; this reward is for
    algorithms that learn navigation end to end.
    """
    if collided:
        return -1.0
    if reached:
        return 1.0
    attract = goal_seeking_reward(distance_before, distance_after, speed, False)
    repel = avoidance_reward(potential_before, potential_after, False, mode=mode)
    return max(-1.0, min(1.0, attract + repel))
