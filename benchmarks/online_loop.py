"""Steps/s of the online loop: ``Collector(frames_per_batch=1)`` + one update per transition.

The paper's regime (spec §3, §5): every collected transition is learned at once, with no replay.
All learners share everything but the network, the loss and the update line, and the same Boltzmann
exploration (eq. 19), on CartPole-v1, in one process, one thread:

- ``policy only``: the collector and the exploring QValueActor(OSELMQNet), no learning (the floor);
- ``RNQL``: OSELMQNet + RNQLLoss + OSELMUpdater (recursive least squares, eq. 15-16);
- ``BPQL``: OSELMQNet(trainable_hidden=True) + DQNLoss + SGD (the paper's baseline);
- ``DQN``: a 2x128 MLP + DQNLoss + Adam, updated on the same [1] batch.

Each learner runs ``--frames`` frames after ``--warmup`` frames (RNQL's initialisation phase is in the
warm-up), ``--repeats`` times interleaved; the table gives the median and the spread.

    python benchmarks/online_loop.py --frames 3000 --repeats 3 --num-hidden 100
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from torchrl.modules import QValueActor

from torchrl_rnql import BoltzmannModule, OSELMQNet, make_learner


def build(algo: str, num_hidden: int, env):
    spec = env.action_spec
    n_obs = env.observation_spec["observation"].shape[-1]
    actor, updater = None, None
    if algo == "policy only":
        actor = QValueActor(OSELMQNet(n_obs, spec.shape[-1], num_hidden, seed=0), spec=spec, in_keys=["observation"])
    else:
        learner = make_learner(algo.lower(), n_obs, spec, num_hidden=num_hidden, seed=0, gamma=0.99,
                               init_samples=num_hidden, alpha=1.0, covariance="shared", chunk_size=None,
                               lr=0.05 if algo == "BPQL" else 1e-3, max_grad_norm=None)
        actor, updater = learner.actor, learner.updater
    exploration = BoltzmannModule(spec)
    return TensorDictSequential(actor, exploration), updater, exploration


def measure(algo: str, frames: int, warmup: int, num_hidden: int) -> float:
    torch.manual_seed(0)
    env = GymEnv("CartPole-v1")
    env.set_seed(0)
    policy, updater, exploration = build(algo, num_hidden, env)
    collector = Collector(env, policy, frames_per_batch=1, total_frames=warmup + frames)
    start = None
    for i, batch in enumerate(collector):
        if i == warmup:
            start = time.perf_counter()
        if updater is not None:
            updater.step(batch)
        exploration.step(1)
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return frames / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--num-hidden", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    algos = ["policy only", "RNQL", "BPQL", "DQN"]
    results = {a: [] for a in algos}
    for _ in range(args.repeats):
        for algo in algos:
            results[algo].append(measure(algo, args.frames, max(args.warmup, args.num_hidden + 1), args.num_hidden))
    rnql = statistics.median(results["RNQL"])
    print(f"| loop (L = {args.num_hidden}) | steps/s (median of {args.repeats}) | min-max | RNQL / this |")
    print("|---|---|---|---|")
    for algo in algos:
        med = statistics.median(results[algo])
        print(f"| {algo} | {med:.0f} | {min(results[algo]):.0f}-{max(results[algo]):.0f} | {rnql / med:.2f} |")


if __name__ == "__main__":
    main()
