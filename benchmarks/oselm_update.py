"""Per-row cost of the OS-ELM sequential update (eq. 15-16): ours against pyoselm and plain numpy.

Three implementations learn the same stream of rows, one row per call, each including its hidden
layer (sigmoid nodes) and the beta update:

* ours: ``torchrl_rnql.OSELM.partial_fit`` (float64, validated input, in-place rank-1 update);
* pyoselm: ``pyoselm.OSELMRegressor.partial_fit`` (re-inverts an L x L matrix per row);
* numpy: a plain Sherman-Morrison loop with no validation (the reference floor);
* torch: the same loop in torch ops (float64, no validation): the floor of torch's dispatch, which
  ours pays for every call on top of the arithmetic.

All run single-threaded. Run:  python benchmarks/oselm_update.py [--sizes 25 50 100 200 500]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import pathlib
import platform
import time

import numpy as np
import torch

from torchrl_rnql import OSELM
from torchrl_rnql.experiments.report.records import git_state

D_IN, D_OUT = 5, 5  # the avoidance module's size: 5 ranges in, 5 actions out


def _time_per_row(step, n_rows: int, budget_s: float) -> float:
    """Mean seconds per call of ``step(i)`` over up to n_rows calls or budget_s seconds."""
    step(0)  # warm-up
    t0 = time.perf_counter()
    i = 0
    while i < n_rows:
        step(i)
        i += 1
        if time.perf_counter() - t0 > budget_s:
            break
    return (time.perf_counter() - t0) / i


def bench_ours(X, T, L, n0, n_rows, budget):
    model = OSELM(D_IN, D_OUT, L, seed=0)
    model.initialize(torch.from_numpy(X[:n0]), torch.from_numpy(T[:n0]), alpha=1.0)
    Xs, Ts = torch.from_numpy(X[n0:]), torch.from_numpy(T[n0:])
    return _time_per_row(lambda i: model.partial_fit(Xs[i], Ts[i]), n_rows, budget)


def bench_pyoselm(X, T, L, n0, n_rows, budget):
    from pyoselm import OSELMRegressor

    model = OSELMRegressor(n_hidden=L, activation_func="sigmoid", random_state=0)
    model.partial_fit(X[:n0], T[:n0])
    Xs, Ts = X[n0:], T[n0:]
    return _time_per_row(lambda i: model.partial_fit(Xs[i : i + 1], Ts[i : i + 1]), n_rows, budget)


def bench_numpy(X, T, L, n0, n_rows, budget):
    rng = np.random.default_rng(0)
    W = rng.uniform(-1, 1, (L, D_IN))
    b = rng.uniform(-1, 1, L)
    H0 = 1.0 / (1.0 + np.exp(-(X[:n0] @ W.T + b)))
    P = np.linalg.inv(H0.T @ H0 + np.eye(L))
    beta = P @ H0.T @ T[:n0]
    Xs, Ts = X[n0:], T[n0:]

    def step(i):
        nonlocal P, beta
        h = 1.0 / (1.0 + np.exp(-(W @ Xs[i] + b)))
        Ph = P @ h
        denom = 1.0 + h @ Ph
        P -= np.outer(Ph, Ph) / denom
        beta += np.outer(Ph / denom, Ts[i] - h @ beta)

    return _time_per_row(step, n_rows, budget)


def bench_torch(X, T, L, n0, n_rows, budget):
    g = torch.Generator().manual_seed(0)
    W = torch.rand(L, D_IN, generator=g, dtype=torch.float64) * 2 - 1
    b = torch.rand(L, generator=g, dtype=torch.float64) * 2 - 1
    X, T = torch.from_numpy(X), torch.from_numpy(T)
    H0 = torch.sigmoid(X[:n0] @ W.T + b)
    P = torch.linalg.inv(H0.T @ H0 + torch.eye(L, dtype=torch.float64))
    beta = P @ H0.T @ T[:n0]
    Xs, Ts = X[n0:], T[n0:]

    def step(i):
        h = torch.sigmoid(torch.mv(W, Xs[i]) + b)
        Ph = torch.mv(P, h)
        denom = 1.0 + float(h @ Ph)
        P.sub_(torch.outer(Ph, Ph).div_(denom))
        beta.add_(torch.outer(Ph / denom, Ts[i] - h @ beta))

    return _time_per_row(step, n_rows, budget)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200, 500])
    parser.add_argument("--rows", type=int, default=3000, help="rows timed per implementation (at most)")
    parser.add_argument("--budget", type=float, default=3.0, help="seconds per implementation and size (at most)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    commit, dirty = git_state(pathlib.Path(__file__).resolve().parent)
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor() or "unknown CPU") if os.path.exists("/proc/cpuinfo") else platform.processor()
    print(f"commit {commit[:12]}{' (dirty tree)' if dirty else ''}, {cpu}, torch {torch.__version__}, "
          f"numpy {np.__version__}, 1 thread, 1-min load {os.getloadavg()[0]:.2f} at the start; "
          "per-row update cost in microseconds\n")
    header = ("| L | ours (µs) | pyoselm (µs) | numpy SM loop (µs) | torch SM loop (µs) | pyoselm / ours "
              "| ours / numpy | ours / torch loop |")
    print(header)
    print("|" + "---|" * 8)
    for L in args.sizes:
        n0 = 2 * L
        X = rng.uniform(-1, 1, (n0 + args.rows + 1, D_IN))
        T = rng.normal(size=(n0 + args.rows + 1, D_OUT))
        ours = bench_ours(X, T, L, n0, args.rows, args.budget)
        py = bench_pyoselm(X, T, L, n0, args.rows, args.budget)
        ref = bench_numpy(X, T, L, n0, args.rows, args.budget)
        tl = bench_torch(X, T, L, n0, args.rows, args.budget)
        print(f"| {L} | {ours * 1e6:.1f} | {py * 1e6:.1f} | {ref * 1e6:.1f} | {tl * 1e6:.1f} | {py / ours:.1f}x "
              f"| {ours / ref:.2f}x | {ours / tl:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
