"""Env-steps/s of N seeded env copies as one batched TorchRL env, against the alternatives.

For N in ``--n`` (default 1 8 20 64) on RNQL/Avoidance-v0 with a random policy, each through

* (a) a loop of ``env.rand_action`` + ``env.step_and_maybe_reset``, and
* (b) a TorchRL ``Collector(env, None, frames_per_batch=N)``,

it measures:

* ``ours``: :class:`torchrl_rnql.vector_env.SeededVectorEnv` (one process, a plain loop);
* ``ours(wrapped)``: the same with ``unwrapped=False`` (gymnasium.make's wrappers and TimeLimit);
* ``SerialEnv``: ``SerialEnv(N, GymEnv)``;
* ``ParallelEnv``: ``ParallelEnv(2, SerialEnv(N/2, GymEnv))``, 2 workers for 2 cores (1 at N=1),
  started by ``fork`` (``spawn``, TorchRL's default, takes 10-25 s per start and stop here);
* ``ParallelEnv(ours)``: ``ParallelEnv(2, SeededVectorEnv(N/2))``, the same with ours in each worker;
* ``SyncVectorEnv``: ``GymWrapper(gymnasium.vector.SyncVectorEnv(N, autoreset_mode=SAME_STEP))``;
* ``GymEnv``: one ``GymEnv`` (N=1 only): today's training path, ``Collector(frames_per_batch=1)``;
* ``raw``: the floor, N unwrapped gymnasium envs stepped in a plain loop with numpy random actions.

Repeats are interleaved (every implementation once, then again) and the median is reported, since
the machine may be shared. Prints markdown tables of steps/s and of ratios; a ratio "ours / X" is
the median over repeats of ours' run r over X's run r (measured seconds apart, so a load change
that slows both cancels). ``--json PATH`` writes every run.

Usage::

    python benchmarks/batched_env.py [--n 1 8 20 64] [--seconds 0.25] [--repeats 5] [--json out.json]
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, GymWrapper, ParallelEnv, SerialEnv

import rnql_envs  # noqa: F401  (registers the ids)
from torchrl_rnql.vector_env import SeededVectorEnv

ENV_ID = "RNQL/Avoidance-v0"
IMPLS = ("ours", "ours(wrapped)", "SerialEnv", "ParallelEnv", "ParallelEnv(ours)", "SyncVectorEnv", "GymEnv")
ALTERNATIVES = ("ours(wrapped)", "SerialEnv", "ParallelEnv", "ParallelEnv(ours)", "SyncVectorEnv")


def _gymenv():
    return GymEnv(ENV_ID, categorical_action_encoding=True)


def _serial(n):
    return SerialEnv(n, _gymenv)


def _ours(n, first_seed=0):
    return SeededVectorEnv(ENV_ID, list(range(first_seed, first_seed + n)))


def _sync_vector(n):
    vec = gym.vector.SyncVectorEnv([functools.partial(gym.make, ENV_ID) for _ in range(n)],
                                   autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return GymWrapper(vec, categorical_action_encoding=True)


def build(impl: str, n: int):
    """The env of ``impl`` with ``n`` copies, or None where it does not apply."""
    workers = min(2, n)
    if impl == "ours":
        return _ours(n)
    if impl == "ours(wrapped)":
        return SeededVectorEnv(ENV_ID, list(range(n)), unwrapped=False)
    if impl == "SerialEnv":
        return _serial(n)
    if impl in ("ParallelEnv", "ParallelEnv(ours)"):
        if n % workers:
            return None
        make = functools.partial(_serial if impl == "ParallelEnv" else _ours, n // workers)
        return ParallelEnv(workers, make, mp_start_method="fork")
    if impl == "SyncVectorEnv":
        return _sync_vector(n)
    if impl == "GymEnv":
        return _gymenv() if n == 1 else None
    raise ValueError(impl)


def _timed(step, frames_per_call: int, seconds: float, warmup: int) -> float:
    for _ in range(warmup):
        step()
    calls, start = 0, time.perf_counter()
    deadline = start + seconds
    while True:
        step()
        calls += 1
        now = time.perf_counter()
        if now >= deadline:
            return calls * frames_per_call / (now - start)


class LoopRunner:
    """``rand_action`` + ``step_and_maybe_reset``, keeping its tensordict between runs."""

    def __init__(self, env) -> None:
        self.env, self.td = env, env.reset()
        self.frames = env.batch_size.numel()

    def step(self) -> None:
        td = self.env.rand_action(self.td)
        _, self.td = self.env.step_and_maybe_reset(td)


class CollectorRunner:
    def __init__(self, env) -> None:
        self.frames = env.batch_size.numel()
        self.collector = Collector(env, None, frames_per_batch=self.frames, total_frames=-1)
        self.iterator = iter(self.collector)

    def step(self) -> None:
        next(self.iterator)

    def close(self) -> None:
        self.collector.shutdown()


class RawRunner:
    """The floor: N unwrapped envs, numpy random actions, the registered step limit by hand."""

    def __init__(self, n: int) -> None:
        self.envs = [gym.make(ENV_ID).unwrapped for _ in range(n)]
        self.limit = gym.spec(ENV_ID).max_episode_steps
        for i, env in enumerate(self.envs):
            env.reset(seed=i)
        self.elapsed = [0] * n
        self.rng = np.random.default_rng(0)
        self.frames = n

    def step(self) -> None:
        actions = self.rng.integers(0, 5, len(self.envs)).tolist()
        elapsed, limit = self.elapsed, self.limit
        for i, env in enumerate(self.envs):
            _, _, term, trunc, _ = env.step(actions[i])
            elapsed[i] += 1
            if term or trunc or elapsed[i] >= limit:
                env.reset()
                elapsed[i] = 0


def measure_n(n: int, seconds: float, repeats: int, records: list) -> None:
    envs = {impl: build(impl, n) for impl in IMPLS}
    envs = {k: v for k, v in envs.items() if v is not None}

    def run(mode: str, runners: dict) -> None:
        for rep in range(repeats):
            for impl, runner in runners.items():
                rate = _timed(runner.step, runner.frames, seconds, warmup=20 if rep == 0 else 3)
                records.append({"n": n, "impl": impl, "mode": mode, "repeat": rep, "steps_per_s": rate})

    loop = {"raw": RawRunner(n), **{impl: LoopRunner(env) for impl, env in envs.items()}}
    run("loop", loop)
    collectors = {impl: CollectorRunner(env) for impl, env in envs.items()}
    run("collector", collectors)
    for runner in collectors.values():
        runner.close()
    for env in envs.values():
        if not env.is_closed:
            env.close()


def paired_ratio(records: list, n: int, mode: str, impl: str, other: str, other_mode: str | None = None):
    """Median over repeats r of rate(impl, run r) / rate(other, run r); None if either is missing."""
    runs = {(r["impl"], r["mode"], r["repeat"]): r["steps_per_s"] for r in records if r["n"] == n}
    other_mode = other_mode or mode
    ratios = [v / runs[(other, other_mode, rep)] for (i, m, rep), v in runs.items()
              if i == impl and m == mode and (other, other_mode, rep) in runs]
    return statistics.median(ratios) if ratios else None


def medians(records: list) -> dict:
    groups: dict = {}
    for r in records:
        groups.setdefault((r["n"], r["impl"], r["mode"]), []).append(r["steps_per_s"])
    return {k: statistics.median(v) for k, v in groups.items()}


def tables(records: list, ns: list[int]) -> str:
    med = medians(records)
    lines = []
    for mode, title in (("loop", "(a) rand_action + step_and_maybe_reset loop"), ("collector", "(b) Collector(frames_per_batch=N)")):
        impls = [i for i in IMPLS if any((n, i, mode) in med for n in ns)]
        lines += [f"\n{title}: env-steps/s (median)\n",
                  "| N | raw floor | " + " | ".join(impls) + " |",
                  "|---:|---:|" + "---:|" * len(impls)]
        for n in ns:
            cells = [f"{med[(n, i, mode)]:,.0f}" if (n, i, mode) in med else "-" for i in impls]
            lines.append(f"| {n} | {med[(n, 'raw', 'loop')]:,.0f} | " + " | ".join(cells) + " |")
        alts = [a for a in ALTERNATIVES if any((n, a, mode) in med for n in ns)]
        lines += [f"\n{title}: ratios\n",
                  "| N | " + " | ".join(f"ours / {a}" for a in alts) + " | ours / raw floor | ours / GymEnv (N=1) |",
                  "|---:|" + "---:|" * (len(alts) + 2)]
        single = med.get((1, "GymEnv", mode))
        for n in ns:
            ours = med[(n, "ours", mode)]
            cells = []
            for a in alts:
                ratio = paired_ratio(records, n, mode, "ours", a)
                cells.append("-" if ratio is None else f"{ratio:.2f}x")
            cells.append(f"{paired_ratio(records, n, mode, 'ours', 'raw', 'loop'):.2f}")
            cells.append(f"{ours / single:.1f}x" if single else "-")
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[1, 8, 20, 64], help="numbers of env copies")
    parser.add_argument("--seconds", type=float, default=0.25, help="duration of each timed run")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved runs per configuration; the median is reported")
    parser.add_argument("--json", metavar="PATH", help="write every run's record here")
    args = parser.parse_args()
    torch.set_num_threads(1)

    records: list = []
    t0 = time.perf_counter()
    for n in args.n:
        measure_n(n, args.seconds, args.repeats, records)
    elapsed = time.perf_counter() - t0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    header = (f"{ENV_ID}, random policy; python {platform.python_version()}, torch {torch.__version__}, "
              f"gymnasium {gym.__version__}, {os.cpu_count()} CPUs, load average {load:.2f} at the end; "
              f"{args.repeats} interleaved runs of {args.seconds:g} s each, median; {elapsed:.0f} s in all")
    print(header)
    print(tables(records, args.n))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"header": header, "env_id": ENV_ID, "seconds": args.seconds, "repeats": args.repeats,
                       "medians": [{"n": n, "impl": i, "mode": m, "steps_per_s": v} for (n, i, m), v in medians(records).items()],
                       "records": records}, f, indent=1)


if __name__ == "__main__":
    main()
