"""Environment step rate of every rnql_envs id beside CartPole-v1, in one run.

Measures steps per second with ``gymnasium.utils.performance.benchmark_step`` (random actions,
automatic resets) for each env built by ``gymnasium.make`` (so with gymnasium's default
wrappers, the same as CartPole), and for the unwrapped env (the fast path of the experiments).
The target is at least 0.2x CartPole's rate with 5 sensors. A second table times the unwrapped robot
envs with their rays and collision test made through pymunk's public queries
(``segment_query_first``, ``shape_query``) against the direct Chipmunk calls of
``rnql_envs._queries.SpaceQueries`` (the default), interleaved in the same run.

``--vector`` times only the avoidance step per env and step, in CPU microseconds (best of
``--repeats``): the single env's Python ``step`` and ``step_without_info`` against
:class:`rnql_envs.vector.AvoidanceVectorEnv` at N = 1, 20 and 64, with the C step and with the
Python step (``compiled=False``), random actions and gymnasium's NEXT_STEP autoreset: the figures
behind "one step or two" in docs/worlds.md.

Usage::

    python benchmarks/env_step.py [--seconds 5] [--worlds simple complex] [--vector]
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np
from gymnasium.utils.performance import benchmark_step

import rnql_envs
from rnql_envs._queries import SpaceQueries
from rnql_envs.robot import OBSTACLE_FILTER

TARGET_RATIO = 0.2


def measure(make, seconds: float, repeats: int) -> float:
    """Best steps/s over ``repeats`` runs of ``benchmark_step`` (the best is the least disturbed)."""
    best = 0.0
    for r in range(repeats):
        env = make()
        best = max(best, benchmark_step(env, target_duration=seconds, seed=r))
        env.close()
    return best


def public_queries(env):
    """``env`` (unwrapped) with its rays and collision test on pymunk's public queries."""
    env.sensor._queries = env.body._queries = SpaceQueries(env.space, OBSTACLE_FILTER, fast=False)
    return env


def single_step_us(method: str, steps: int) -> float:
    """CPU microseconds of one unwrapped avoidance step (``method``: ``step`` or ``step_without_info``)."""
    env = rnql_envs.AvoidanceEnv("simple")
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 5, steps).tolist()
    step = getattr(env, method)
    t = time.process_time()
    for a in actions:
        out = step(a)
        if out[2] or out[3]:
            env.reset()
    return (time.process_time() - t) / steps * 1e6


def vector_step_us(n: int, compiled: bool, steps: int) -> float:
    """CPU microseconds per env of one ``AvoidanceVectorEnv(n).step`` (autoresets included)."""
    envs = rnql_envs.vector.AvoidanceVectorEnv(n, world="simple", compiled=compiled)
    assert envs.compiled == compiled, "the C step is not available here"
    envs.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 5, (steps, n))
    t = time.process_time()
    for a in actions:
        envs.step(a)
    return (time.process_time() - t) / (steps * n) * 1e6


def vector_table(repeats: int, steps: int = 3000) -> None:
    import rnql_envs.vector  # noqa: F401

    rows = [("AvoidanceEnv.step (Python)", min(single_step_us("step", steps) for _ in range(repeats))),
            ("AvoidanceEnv.step_without_info (Python)",
             min(single_step_us("step_without_info", steps) for _ in range(repeats)))]
    for n in (1, 20, 64):
        for compiled in (True, False):
            us = min(vector_step_us(n, compiled, max(steps // n, 50)) for _ in range(repeats))
            rows.append((f"AvoidanceVectorEnv, N = {n}, {'C' if compiled else 'Python'} step", us))
    print("| avoidance step (simple world, random actions) | CPU us per env-step | / Python step |")
    print("|---|---:|---:|")
    for name, us in rows:
        print(f"| {name} | {us:.1f} | {us / rows[0][1]:.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each benchmark_step run")
    parser.add_argument("--repeats", type=int, default=2, help="runs per configuration; the best is kept")
    parser.add_argument("--worlds", nargs="+", default=["simple", "complex"], help="worlds for the avoidance/navigation ids")
    parser.add_argument("--vector", action="store_true", help="only the avoidance step's table: C and Python, N = 1 to 64")
    args = parser.parse_args()
    if args.vector:
        vector_table(max(args.repeats, 3))
        return

    cartpole = measure(lambda: gym.make("CartPole-v1"), args.seconds, args.repeats)
    cartpole_raw = measure(lambda: gym.make("CartPole-v1").unwrapped, args.seconds, args.repeats)
    rows = [("CartPole-v1", "-", cartpole, cartpole_raw)]
    for env_id in rnql_envs.ENV_IDS:
        worlds = ["open"] if env_id == "RNQL/GoalSeeking-v0" else args.worlds
        for world in worlds:
            wrapped = measure(lambda: gym.make(env_id, world=world), args.seconds, args.repeats)
            raw = measure(lambda: gym.make(env_id, world=world).unwrapped, args.seconds, args.repeats)
            rows.append((env_id, world, wrapped, raw))

    print(f"python {platform.python_version()}, gymnasium {gym.__version__}, {platform.machine()}; "
          f"{args.seconds:g} s x {args.repeats} runs, best kept; 5 sensors, discrete actions, random policy\n")
    print("| env | world | steps/s (gym.make) | x CartPole | steps/s (unwrapped) | x CartPole (unwrapped) |")
    print("|---|---|---:|---:|---:|---:|")
    for env_id, world, wrapped, raw in rows:
        print(f"| {env_id} | {world} | {wrapped:,.0f} | {wrapped / cartpole:.2f} | {raw:,.0f} | {raw / cartpole_raw:.2f} |")
    worst = min(w / cartpole for _, _, w, _ in rows[1:])
    print(f"\nworst ratio (gym.make): {worst:.2f}; target >= {TARGET_RATIO}: {'met' if worst >= TARGET_RATIO else 'NOT met'}")
    print("\n| env | world | steps/s, direct Chipmunk queries | steps/s, pymunk's public queries | direct / public |")
    print("|---|---|---:|---:|---:|")
    for env_id, world, _, _ in rows[1:]:
        direct = measure(lambda: gym.make(env_id, world=world).unwrapped, args.seconds, args.repeats)
        public = measure(lambda: public_queries(gym.make(env_id, world=world).unwrapped), args.seconds, args.repeats)
        print(f"| {env_id} | {world} | {direct:,.0f} | {public:,.0f} | {direct / public:.2f}x |")


if __name__ == "__main__":
    main()
