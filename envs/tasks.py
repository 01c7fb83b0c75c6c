"""The three robot tasks as gymnasium environments; their rewards are in :mod:`rnql_envs.rewards`.

- :class:`AvoidanceEnv` (``RNQL/Avoidance-v0``): wander without collision.
  Observation ``d_i / d_max`` per sensor; reward :func:`avoidance_reward`; terminated on collision.
- :class:`GoalSeekingEnv` (``RNQL/GoalSeeking-v0``): reach the goal, obstacles ignored.
  Observation ``[theta_e / pi, d_g / D]``; reward :func:`goal_seeking_reward`; terminated at the
  goal, or on touching a wall or obstacle (there are none in its ``open`` training world).
- :class:`NavigationEnv` (``RNQL/Navigation-v0``): reach the goal without collision.
  Observation ``[d_1/d_max, ..., d_n/d_max, theta_e/pi, d_g/D]``; reward
  :func:`navigation_reward`; terminated at the goal or on collision. The switching navigator
  (eq. 9) reads the first ``n`` entries as the avoidance state and the last two as the
  goal-seeking state.

Here ``d_i`` are the range readings (map units), ``d_max`` the sensor range, ``d_g`` the distance
from the robot's centre to the goal, ``D`` the arena diagonal and
``theta_e = wrap(atan2(y_g - y, x_g - x) - theta)`` in ``(-pi, pi]`` the heading error.

Every step returns ``info`` with exactly these keys: ``"pose"`` (``np.ndarray [x, y, theta]``),
``"ranges"`` (``np.ndarray`` of raw ranges, map units), ``"min_range"`` (``np.float64``, map
units), ``"collision"`` (``np.bool_``) and ``"goal_distance"`` (``np.float64``, map units; NaN when
the task has no goal). The scalars are numpy scalars so TorchRL's info dict reader takes them.

Version history: v0 is the first release.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from .rewards import avoidance_reward, goal_seeking_reward, navigation_reward
from .robot_env import RobotEnv
from .world import World

__all__ = ["AvoidanceEnv", "GoalSeekingEnv", "NavigationEnv"]


class AvoidanceEnv(RobotEnv):
    """``RNQL/Avoidance-v0``: move among obstacles without collision, no target.

    Observation: ``Box(0, 1, (n,), float32)``, the ranges ``d_i / d_max``.
    Action: ``Discrete(len(actions))`` heading changes, or wheel speeds if ``continuous``.
    Reward: :func:`avoidance_reward` (-1 on collision, else ``-clip(U_rep, 0, 1)`` by default).
    Terminated: on collision. ``info["goal_distance"]`` is the distance to the world's default
    goal (NaN if the world has none), for logging only.

    Constructor arguments are those of :class:`RobotEnv`; the registered default world is
    ``"simple"``, the training world of the paper.
    """

    def _observation_space(self) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(len(self.sensor),), dtype=np.float32)

    def _observe(self) -> np.ndarray:
        return np.array(self._fractions, dtype=np.float32)

    def _outcome(self, collided, reached, potential_before, distance_before):
        reward = avoidance_reward(potential_before, self._potential, collided, mode=self.repulsive_mode,
                                  turn_fraction=self._turn_fraction, forward_reward=self.forward_reward)
        return reward, collided


class GoalSeekingEnv(RobotEnv):
    """``RNQL/GoalSeeking-v0``: move to the goal, obstacles not sensed.

    Observation: ``Box([-1, 0], [1, 1], float32)``, ``[theta_e / pi, d_g / D]`` with ``D`` the
    arena diagonal.
    Reward: :func:`goal_seeking_reward` (+1 within ``goal_radius`` of the goal, else
    ``(d_g(t) - d_g(t+1)) / v``); -1 when the body touches a wall or an obstacle.
    Terminated: at the goal, or on touching a wall or obstacle. The module is trained in the
    obstacle-free ``open`` world, where only the arena walls can be hit; ending the episode there
    keeps the robot inside the arena without giving the module a sense it does not have.
    """

    requires_goal = True

    def _observation_space(self) -> spaces.Box:
        return spaces.Box(np.array([-1.0, 0.0], dtype=np.float32), np.array([1.0, 1.0], dtype=np.float32), dtype=np.float32)

    def _observe(self) -> np.ndarray:
        return np.array(self._goal_features(), dtype=np.float32)

    def _outcome(self, collided, reached, potential_before, distance_before):
        if collided:
            return -1.0, True
        return goal_seeking_reward(distance_before, self._distance, self.speed, reached), reached

    def __init__(self, world: str | Path | World = "open", **kwargs: Any) -> None:
        kwargs.setdefault("repulsive_gain", 0.0)  # no ranges in the state: skip the potential
        super().__init__(world, **kwargs)


class NavigationEnv(RobotEnv):
    """``RNQL/Navigation-v0``: reach the goal without collision (the combined task, switched by eq. 9).

    Observation: ``Box(low=[0]*n + [-1, 0], high=[1]*n + [1, 1], float32)``, the ranges
    ``d_i / d_max`` followed by ``[theta_e / pi, d_g / D]``.
    Reward: :func:`navigation_reward`. Terminated: at the goal or on collision.

    The switching navigator (eq. 9) splits the observation: use the avoidance module on
    ``obs[:n]`` when ``min(obs[:n]) * sensor_range < safe_distance``, else the goal-seeking module
    on ``obs[n:]``; :meth:`needs_avoidance` applies that rule.
    """

    requires_goal = True

    def _observation_space(self) -> spaces.Box:
        n = len(self.sensor)
        low = np.array([0.0] * n + [-1.0, 0.0], dtype=np.float32)
        high = np.ones(n + 2, dtype=np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def _observe(self) -> np.ndarray:
        return np.array(self._fractions + self._goal_features(), dtype=np.float32)

    def _outcome(self, collided, reached, potential_before, distance_before):
        reward = navigation_reward(
            distance_before, self._distance, self.speed, potential_before, self._potential,
            reached=reached, collided=collided, mode=self.repulsive_mode,
        )
        return reward, collided or reached

    def needs_avoidance(self, observation: np.ndarray) -> bool:
        """The switching function (eq. 9): True when the nearest reading is below safe_distance."""
        n = len(self.sensor)
        return float(np.min(observation[:n])) * self.sensor_range < self.safe_distance
