"""Greedy evaluation cost: TorchRL's tensordict path against the lean numpy path (issue D's "measure,
then choose").

The paper's protocol runs frozen greedy policies for up to 50,000 steps, many times per trial. This
times the same avoidance policy (an OSELMQNet, L = 50) in `RNQL/Avoidance-v0` three ways, in one run:

* TorchRL: `GymEnv(...).rollout(policy=QValueActor(net))`;
* TorchRL, no env checks: the same with `GymEnv` built on the unwrapped environment;
* lean: a plain gymnasium loop over `env.unwrapped` with `GreedyQPolicy` (numpy), as the scripts use;
* lean, public queries: the same with the environment's rays and collision test made through
  pymunk's public `segment_query_first` / `shape_query` (what the environments did before
  `rnql_envs._queries.SpaceQueries`), the same answers bit for bit;
* lockstep: `lockstep_rollouts` over 4 and 12 copies (the four-start stop-rule check; the twelve
  test runs of a trial), one forward pass per step for all of them; the rate counts every run's steps;
  each with the Python step (``compiled=False``) and with the avoidance step in C (``rnql_envs._fast``,
  the same runs bit for bit), the default where it is built.

    python benchmarks/greedy_eval.py [--steps 5000]
"""
from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
from torchrl.envs import GymEnv, GymWrapper
from torchrl.modules import QValueActor

import rnql_envs  # noqa: F401
from rnql_envs._queries import SpaceQueries
from rnql_envs.robot import OBSTACLE_FILTER
from torchrl_rnql import GreedyQPolicy, OSELMQNet, greedy_rollout
from torchrl_rnql.evaluation import lockstep_rollouts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    net = OSELMQNet(5, 5, 50, seed=0)
    # a policy that never collides for long enough to time: spin (the env does not stop it)
    with torch.no_grad():
        net.beta.zero_()
        net.beta[:, 4] = 1.0
    kwargs = dict(world="simple", start="nav_1", max_episode_steps=args.steps + 1)
    rows = []

    env = GymEnv("RNQL/Avoidance-v0", categorical_action_encoding=True, **kwargs)
    actor = QValueActor(net, spec=env.action_spec, in_keys=["observation"])
    t = time.perf_counter()
    with torch.no_grad():
        td = env.rollout(args.steps, policy=actor, break_when_any_done=True)
    rows.append(("TorchRL GymEnv.rollout", td.shape[0] / (time.perf_counter() - t)))

    raw = gym.make("RNQL/Avoidance-v0", **kwargs).unwrapped
    wrapped = GymWrapper(raw, categorical_action_encoding=True)
    t = time.perf_counter()
    with torch.no_grad():
        td = wrapped.rollout(args.steps, policy=actor, break_when_any_done=True)
    rows.append(("TorchRL GymWrapper(unwrapped).rollout", td.shape[0] / (time.perf_counter() - t)))

    lean = gym.make("RNQL/Avoidance-v0", **kwargs).unwrapped
    policy = GreedyQPolicy(net)
    t = time.perf_counter()
    r = greedy_rollout(lean, policy, max_steps=args.steps)
    rows.append(("lean: unwrapped env + GreedyQPolicy (numpy)", r.steps / (time.perf_counter() - t)))

    lean_rate = rows[-1][1]

    public = gym.make("RNQL/Avoidance-v0", **kwargs).unwrapped
    public.reset()
    public.sensor._queries = public.body._queries = SpaceQueries(public.space, OBSTACLE_FILTER, fast=False)
    t = time.perf_counter()
    r = greedy_rollout(public, policy, max_steps=args.steps)
    rows.append(("lean, pymunk's public queries", r.steps / (time.perf_counter() - t)))

    for copies in (4, 12):
        for compiled in (False, True):
            envs = [gym.make("RNQL/Avoidance-v0", **kwargs).unwrapped for _ in range(copies)]
            t = time.perf_counter()
            runs = lockstep_rollouts(envs, policy, max_steps=args.steps, compiled=compiled)
            rows.append((f"lean, lockstep_rollouts over {copies} runs, {'C' if compiled else 'Python'} step",
                         sum(r.steps for r in runs) / (time.perf_counter() - t)))
    print(f"greedy evaluation, {args.steps} steps, 1 thread\n")
    print("| path | steps/s | lean / this |")
    print("|---|---|---|")
    for name, rate in rows:
        print(f"| {name} | {rate:,.0f} | {lean_rate / rate:.1f}x |")
    print(f"\n50,000 greedy steps: {50_000 / rows[0][1]:.0f} s through TorchRL, {50_000 / lean_rate:.1f} s on the lean path")


if __name__ == "__main__":
    main()
