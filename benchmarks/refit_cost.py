"""What one fitted-Q refit of the robust preset costs on one core (docs/robust.md).

    python benchmarks/refit_cost.py --rows 100000 --hidden 256 512

For each L: one feature pass h(s) over the replay (float64, sigmoid nodes, 6 inputs as Acrobot's),
h(s') by ``next_features`` (episodes of 200 steps), and 3 sweeps of ``fitted_q_sweeps`` (3 actions),
median of ``--repeats``; plus the refits' total for a 100,000-frame run refitted every 100 frames,
estimated as (sum of the replay sizes at its refits) x (cost per row of one refit).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", type=int, default=100_000)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 512])
    p.add_argument("--repeats", type=int, default=3)
    ns = p.parse_args(sys.argv[1:] if argv is None else argv)
    if ns.rows < 2 or ns.repeats < 1 or min(ns.hidden) < 1:
        p.error("--rows must be >= 2, --repeats and --hidden >= 1")
    import torch

    from torchrl_rnql.oselm.hidden import hidden_features
    from torchrl_rnql.robust import fitted_q_sweeps, next_features

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    n, d, A = ns.rows, 6, 3
    obs = torch.rand(n + 1, d, generator=g, dtype=torch.float64) * 2 - 1
    nxt = obs[1:].clone()
    nxt[199::200] = torch.rand(nxt[199::200].shape, generator=g, dtype=torch.float64)  # episode ends
    obs = obs[:-1]
    act, reward = torch.randint(0, A, (n,), generator=g), -torch.ones(n, dtype=torch.float64)
    cont = torch.full((n,), 0.99, dtype=torch.float64)
    print("| L | feature pass s | h(s') by next_features s | 3 sweeps s | refit s | refits of a 100k-frame run, every 100 frames, s |")
    print("|---|---|---|---|---|---|")
    for L in ns.hidden:
        W = torch.rand(L, d, generator=g, dtype=torch.float64) * 8 - 4
        b = torch.rand(L, generator=g, dtype=torch.float64) * 8 - 4
        feats = lambda x: hidden_features(x, W, b, "sigmoid")  # noqa: E731
        H = feats(obs)
        gram = torch.stack([H[act == a].T @ H[act == a] for a in range(A)])
        beta0 = torch.zeros(L, A, dtype=torch.float64)
        times = {"feat": [], "next": [], "sweeps": []}
        def timed(key, fn):
            t = time.perf_counter()
            out = fn()
            times[key].append(time.perf_counter() - t)
            return out

        for _ in range(ns.repeats):
            H = timed("feat", lambda: feats(obs))
            Hn = timed("next", lambda: next_features(H, obs, nxt, feats))
            timed("sweeps", lambda: fitted_q_sweeps(H, Hn, act, reward, cont, gram, 1.0, beta0, 3))
        f, nx, sw = (statistics.median(times[k]) for k in ("feat", "next", "sweeps"))
        refit = f + nx + sw
        rows = sum(range(100, 100_001, 100))  # the replay sizes at the refits of a 100,000-frame run
        print(f"| {L} | {f:.3f} | {nx:.3f} | {sw:.3f} | {refit:.3f} | {refit / n * rows:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
