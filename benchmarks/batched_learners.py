"""Trial-steps per second of N learners in one pipeline against N sequential single runs, and the floor.

    python benchmarks/batched_learners.py [--steps 500] [--ns 1 8 20 64] [--algos rnql bpql] [--batched_only] [--json PATH]

For RNQL (per-action P, L = 50), BPQL and (with ``--algos dqn``) DQN (MLP 64x64, Adam at 1e-3,
minibatch 32) on RNQL/Avoidance-v0, at each N:

* batched: ``train_batch`` on N seeds, ``--steps`` learning steps each (no greedy checks);
* sequential: N single ``train`` runs of the same configuration, one after another (``train`` is
  ``train_batch`` with one learner, as ``rnql-train`` runs it; the tables of December 2026 before the
  22nd measured ``train``'s own loop, a TorchRL ``Collector`` of one ``GymEnv``, for RNQL and BPQL);
* ratio = batched / sequential trial-steps per second;
* batched per CPU second: the batched run's trial-steps over the process's CPU time
  (``time.process_time``, one torch thread), the steadier figure on a machine other jobs share.

``--batched_only`` skips the sequential runs (their columns read nan).

The floor, measured in the same run, is what one learner-step needs at least: one raw environment
step (the unwrapped gymnasium env) plus one rank-1 recursive least-squares update
(``RecursiveLeastSquares.update_unchecked``, L = 50). The "/ floor" column is the batched per-learner
cost (1 / batched trial-steps per second) over that floor. The batched env copies step in C where
``rnql_envs._core`` is built (the same values bit for bit), so the last column divides by the floor
with that env step instead (64 envs stepped per call).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch

import rnql_envs  # noqa: F401
from torchrl_rnql.experiments.batched_training import train_batch
from torchrl_rnql.experiments.checkpoints import atomic_write_bytes
from torchrl_rnql.experiments.config import make_config
from torchrl_rnql.experiments.report.records import git_state
from torchrl_rnql.experiments.training import train
from torchrl_rnql.oselm import RecursiveLeastSquares


def floor_us(repeats: int = 20_000) -> tuple[float, float]:
    env = gym.make("RNQL/Avoidance-v0", world="simple", start="random").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, repeats)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    env_us = (time.perf_counter() - t) / repeats * 1e6
    c_env_us = _c_env_step_us(repeats)
    L = 50
    rls = RecursiveLeastSquares(L)
    H0 = torch.rand(200, L, dtype=torch.float64)
    beta, _ = rls.initialize(H0, torch.rand(200, 1, dtype=torch.float64), alpha=1.0)
    rows = torch.rand(repeats, 1, L, dtype=torch.float64)
    ys = torch.rand(repeats, 1, 1, dtype=torch.float64)
    t = time.perf_counter()
    for h, y in zip(rows, ys):
        rls.update_unchecked(beta, h, y)
    rls_us = (time.perf_counter() - t) / repeats * 1e6
    return env_us, c_env_us, rls_us


def _c_env_step_us(repeats: int, n: int = 64) -> float:
    """One env step in C (rnql_envs._fast), per env, when ``n`` envs step in one call; nan if not built."""
    from rnql_envs import _fast

    envs = [gym.make("RNQL/Avoidance-v0", world="simple", start="random").unwrapped for _ in range(n)]
    cores = [_fast.core_for(e) for e in envs]
    if any(c is None for c in cores):
        return float("nan")
    for i, (env, core) in enumerate(zip(envs, cores)):
        env.reset(seed=i)
        _fast.load(core, env)
    obs, reward, flags = np.empty((n, 5), np.float32), np.empty(n), np.zeros(n, np.uint8)
    actions = np.random.default_rng(0).integers(0, 5, (repeats // n + 1, n))
    t = time.perf_counter()
    for a in actions:
        if _fast._core.advance(cores, a, obs, reward, flags):
            for i in np.flatnonzero(flags).tolist():
                _fast.store(cores[i], envs[i], True)
                envs[i].reset()
                _fast.load(cores[i], envs[i])
    return (time.perf_counter() - t) / (len(actions) * n) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--ns", type=int, nargs="+", default=[1, 8, 20, 64])
    parser.add_argument("--algos", nargs="+", default=["rnql", "bpql"], choices=["rnql", "bpql", "dqn"])
    parser.add_argument("--batched_only", action="store_true", help="skip the sequential runs")
    parser.add_argument("--json", default=None, help="write the records to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env_us, c_env_us, rls_us = floor_us()
    floor, c_floor = env_us + rls_us, c_env_us + rls_us
    records = []
    print(f"floor: one env step {env_us:.1f} us + one rank-1 update {rls_us:.1f} us = {floor:.1f} us per learner-step")
    print(f"floor with the C env step (64 envs a call): {c_env_us:.1f} us + {rls_us:.1f} us = {c_floor:.1f} us\n")
    print("| algo | N | batched trial-steps/s | sequential trial-steps/s | batched / sequential "
          "| per-learner us (batched) | / floor | / floor with the C step | batched trial-steps per CPU s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for algo in args.algos:
        for n in args.ns:
            base = dict(algo=algo, num_hidden=50, init_samples=100, max_train_steps=args.steps, check_every=10**9,
                        progress=False, tensorboard=False, checkpoint_every=0, **(dict(lr=1e-3) if algo == "dqn" else {}))
            cfgs = [make_config(**base, seed=1000 + i) for i in range(n)]
            with tempfile.TemporaryDirectory() as tmp:
                t, cpu = time.perf_counter(), time.process_time()
                train_batch(cfgs, tmp)
                batched = n * args.steps / (time.perf_counter() - t)
                batched_cpu = n * args.steps / (time.process_time() - cpu)
                t = time.perf_counter()
                for cfg in ([] if args.batched_only else cfgs):
                    # the batched run's modules are there: a timing run replaces them
                    train(cfg, tmp, overwrite=True)
                sequential = n * args.steps / (time.perf_counter() - t) if not args.batched_only else float("nan")
            per_learner = 1e6 / batched
            records.append(dict(algo=algo, n=n, batched_sps=round(batched, 1), sequential_sps=round(sequential, 1),
                                ratio=round(batched / sequential, 2), per_learner_us=round(per_learner, 1),
                                floor_us=round(floor, 1), per_learner_over_floor=round(per_learner / floor, 2),
                                c_floor_us=round(c_floor, 1), per_learner_over_c_floor=round(per_learner / c_floor, 2),
                                batched_cpu_sps=round(batched_cpu, 1)))
            print(f"| {algo} | {n} | {batched:,.0f} | {sequential:,.0f} | {batched / sequential:.1f}x | "
                  f"{per_learner:.0f} | {per_learner / floor:.1f}x | {per_learner / c_floor:.1f}x | {batched_cpu:,.0f} |",
                  flush=True)
    if args.json:
        commit, dirty = git_state(pathlib.Path(__file__).resolve().parent)
        for r in records:  # what produced them: the learning steps and the code
            r.update(steps=args.steps, commit=commit + ("-dirty" if dirty else ""))
        text = json.dumps(records, indent=1).encode()
        atomic_write_bytes(args.json, lambda f: f.write(text))  # never a half-written file


if __name__ == "__main__":
    main()
