"""Where a step's time goes: the raw robot env step, the lean greedy forward pass, and the pieces of
one batched RNQL learning step at N learners (the loop of ``train_batch``, timed piece by piece).

    python benchmarks/step_pieces.py [--n 20] [--steps 1500] [--repeats 3] [--without_memo] [--python_step]

RNQL per-action P, L = 50, RNQL/Avoidance-v0 (simple, random starts), as benchmarks/batched_learners.py;
the first 500 steps (the initial chunk N0 = 100 and the LSQI starts) are not timed. Each figure is
the median over ``--repeats`` runs, one thread.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictSequential

import rnql_envs  # noqa: F401
from torchrl_rnql import GreedyQPolicy, OSELMQNet
from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner
from torchrl_rnql.vector_env import SeededVectorEnv

PIECES = ("policy", "env copies", "updater", "exploration", "bookkeeping")


def env_and_forward_us(steps: int = 20_000) -> tuple[float, float]:
    env = gym.make("RNQL/Avoidance-v0", world="simple", start="random").unwrapped
    obs, _ = env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 5, steps).tolist()
    t = time.perf_counter()
    for a in actions:
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
    env_us = (time.perf_counter() - t) / steps * 1e6
    policy = GreedyQPolicy(OSELMQNet(5, 5, 50, seed=0))
    t = time.perf_counter()
    for _ in range(steps):
        policy(obs)
    return env_us, (time.perf_counter() - t) / steps * 1e6


def batched_pieces_us(n: int, steps: int, warmup: int = 500) -> dict:
    seeds = list(range(1000, 1000 + n))
    env = SeededVectorEnv("RNQL/Avoidance-v0", seeds, world="simple", start="random")
    learner = make_batched_learner("rnql", 5, 5, seeds, num_hidden=50, init_samples=100, alpha=1.0,
                                   covariance="per_action")
    explore = BatchedBoltzmann(seeds)
    policy, active = TensorDictSequential(learner.actor, explore), torch.ones(n, dtype=torch.bool)
    totals = dict.fromkeys(PIECES, 0.0)
    td = env.reset()
    for step in range(warmup + steps):
        t0 = time.perf_counter()
        with torch.no_grad():
            td = policy(td)
        t1 = time.perf_counter()
        transition, td = env.step_and_maybe_reset(td)
        t2 = time.perf_counter()
        learner.updater.step(transition, active)
        t3 = time.perf_counter()
        explore.step(1, active)
        t4 = time.perf_counter()
        nxt = transition["next"]  # train_batch's per-step bookkeeping
        _ = nxt["reward"].reshape(n).to(torch.float64) * active
        done = nxt["done"].reshape(n) & active
        done.nonzero().flatten().tolist()
        t5 = time.perf_counter()
        if step >= warmup:
            for name, dt in zip(PIECES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                totals[name] += dt
    env.close()
    return {name: total / steps * 1e6 for name, total in totals.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--without_memo", action="store_true",
                        help="the policy computes h(s) itself (no BatchedOSELMQNet.remember_features): for an A/B")
    parser.add_argument("--python_step", action="store_true",
                        help="the env copies step in Python (RNQL_PYTHON_STEP=1, not the robot vector env's C step): for an A/B")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.python_step:
        os.environ["RNQL_PYTHON_STEP"] = "1"  # rnql_envs._fast.available() reads it on first use
    if args.without_memo:
        from torchrl_rnql.batched import BatchedOSELMQNet

        BatchedOSELMQNet.remember_features = lambda self, observation, H: None
    lean = [env_and_forward_us() for _ in range(args.repeats)]
    print(f"raw env step (unwrapped, random actions): {statistics.median(e for e, _ in lean):.1f} us; "
          f"GreedyQPolicy forward of one observation (L = 50): {statistics.median(f for _, f in lean):.1f} us\n")
    runs = [batched_pieces_us(args.n, args.steps) for _ in range(args.repeats)]
    print(f"one batched RNQL learning step, N = {args.n} (median of {args.repeats} runs of {args.steps} steps)\n")
    print("| piece | us per step | min-max |")
    print("|---|---|---|")
    for name in PIECES:
        values = [r[name] for r in runs]
        print(f"| {name} | {statistics.median(values):.0f} | {min(values):.0f}-{max(values):.0f} |")
    totals = [sum(r.values()) for r in runs]
    print(f"| total | {statistics.median(totals):.0f} | {min(totals):.0f}-{max(totals):.0f} |")


if __name__ == "__main__":
    main()
