"""rnql_envs: the mobile-robot worlds of Yang, Shi & Rong (2016) on pymunk, with the gymnasium API.

Importing the package registers three environments with ``gymnasium.register``:

=========================  =======================  =============  =================
id                         class                    default world  max_episode_steps
=========================  =======================  =============  =================
``RNQL/Avoidance-v0``      :class:`AvoidanceEnv`    ``simple``     1000
``RNQL/GoalSeeking-v0``    :class:`GoalSeekingEnv`  ``open``       500
``RNQL/Navigation-v0``     :class:`NavigationEnv`   ``simple``     1000
=========================  =======================  =============  =================

Example::

    import gymnasium as gym
    import rnql_envs  # registers the ids

    env = gym.make("RNQL/Avoidance-v0", world="complex", start="nav_1")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(2)  # straight ahead

A worker process started with "spawn" or "forkserver" never runs the parent's ``import rnql_envs``;
there, name the module in the id: ``gym.make("rnql_envs:RNQL/Avoidance-v0")`` (docs/worlds.md,
"Vectorised and parallel environments"). Where the project is installed, its ``rnql_envs.pth``
also registers the bare ids whenever gymnasium is imported (:mod:`rnql_envs.registration`).

The package imports numpy, pymunk, pyyaml and gymnasium only (no torch).
"""

from __future__ import annotations

from .registration import ENV_IDS, register_envs
from .actions import InvalidActionError
from .robot import (
    BODY_LENGTH,
    BODY_WIDTH,
    HALF_AXLE,
    STEP_SECONDS,
    WHEEL_RADIUS,
    DifferentialDrive,
    RobotBody,
    ShapeCategory,
    wrap_angle,
)
from .sensors import RangeSensor
from .rewards import avoidance_reward, goal_seeking_reward, navigation_reward, repulsive_potential
from .robot_env import DEFAULT_ACTIONS, DEFAULT_SENSOR_ANGLES, RobotEnv
from .tasks import AvoidanceEnv, GoalSeekingEnv, NavigationEnv
from .world import World
from .world_file import WorldFileError, available_worlds
from ._world_io import atomic_write
from .rendering import plot_trajectory, plot_world, trajectory_from_infos

__all__ = [
    "ENV_IDS",
    "AvoidanceEnv",
    "GoalSeekingEnv",
    "NavigationEnv",
    "RobotEnv",
    "World",
    "WorldFileError",
    "atomic_write",
    "InvalidActionError",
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

# The ids may already be registered: the installed rnql_envs.pth registers them (with the same
# entry points) as soon as gymnasium is imported; see rnql_envs.registration.
register_envs()
