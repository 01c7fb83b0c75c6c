"""rnql_envs: the mobile-robot worlds of Yang, Shi & Rong (2016) on pymunk, with the gymnasium API.

Importing the package registers three environments with ``gymnasium.register``:

============================  ===================  =================  ==================
id                            class                default world      max_episode_steps
============================  ===================  =================  ==================
``RNQL/Avoidance-v0``         :class:`AvoidanceEnv`    ``simple``     1000
``RNQL/GoalSeeking-v0``       :class:`GoalSeekingEnv`  ``open``       500
``RNQL/Navigation-v0``        :class:`NavigationEnv`   ``simple``     1000
============================  ===================  =================  ==================

Example::

    import gymnasium as gym
    import rnql_envs  # registers the ids

    env = gym.make("RNQL/Avoidance-v0", world="complex", start="nav_1")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(2)  # straight ahead

The package imports numpy, pymunk, pyyaml and gymnasium only (no torch).
"""

from __future__ import annotations

import gymnasium as gym

from .robot import (
    BODY_LENGTH,
    BODY_WIDTH,
    HALF_AXLE,
    STEP_SECONDS,
    WHEEL_RADIUS,
    DifferentialDrive,
    RangeSensor,
    RobotBody,
    ShapeCategory,
    wrap_angle,
)
from .tasks import (
    DEFAULT_ACTIONS,
    DEFAULT_SENSOR_ANGLES,
    AvoidanceEnv,
    GoalSeekingEnv,
    NavigationEnv,
    RobotEnv,
    avoidance_reward,
    goal_seeking_reward,
    navigation_reward,
    repulsive_potential,
)
from .world import World, WorldFileError, available_worlds
from .rendering import plot_trajectory, plot_world, trajectory_from_infos

__all__ = [
    "ENV_IDS",
    "AvoidanceEnv",
    "GoalSeekingEnv",
    "NavigationEnv",
    "RobotEnv",
    "World",
    "WorldFileError",
    "available_worlds",
    "DifferentialDrive",
    "RobotBody",
    "RangeSensor",
    "ShapeCategory",
    "wrap_angle",
    "repulsive_potential",
    "avoidance_reward",
    "goal_seeking_reward",
    "navigation_reward",
    "plot_trajectory",
    "plot_world",
    "trajectory_from_infos",
    "DEFAULT_ACTIONS",
    "DEFAULT_SENSOR_ANGLES",
    "WHEEL_RADIUS",
    "HALF_AXLE",
    "STEP_SECONDS",
    "BODY_LENGTH",
    "BODY_WIDTH",
]

ENV_IDS = {
    "RNQL/Avoidance-v0": ("rnql_envs.tasks:AvoidanceEnv", 1000),
    "RNQL/GoalSeeking-v0": ("rnql_envs.tasks:GoalSeekingEnv", 500),
    "RNQL/Navigation-v0": ("rnql_envs.tasks:NavigationEnv", 1000),
}
"""Registered ids -> (entry point, registered max_episode_steps)."""

for _env_id, (_entry_point, _max_steps) in ENV_IDS.items():
    # Re-importing (e.g. importlib.reload) must not warn about overriding a registration.
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point=_entry_point, max_episode_steps=_max_steps)
