"""Soak test of recursive least squares with forgetting (eq. 15-16): long runs of one-row updates.

For each forgetting factor, data kind and covariance path it runs ``--updates`` one-row updates
through the public API (``RecursiveLeastSquares.update`` for the shared covariance,
``PerActionRLS.update_taken`` for one covariance per action) and reports, at checkpoints along the
run:

* ``asym``: max |P - P^T| / max |P| (the worst checkpoint; the checkpoints fall between the
  additions of the prior, which symmetrise P exactly);
* ``min eig``: the smallest eigenvalue of P seen at a checkpoint, and whether Cholesky succeeded at
  every one;
* ``beta err``: ||beta - beta_ref||_F / ||beta_ref||_F, the worst checkpoint, against the batch
  solution the formulation equals (below), computed independently by an incremental QR of the
  weighted rows;
* ``held back``: the fraction of updates in which forgetting was switched off (the trace cap of the
  old formulation; the regularised formulation has no such switch);
* ``us/update``: the median over blocks of 10^4 updates of the time spent in the update calls only.

The batch solution after ``n`` calls, with ``f_j`` the forgetting applied at call ``j`` (``lambda_f``,
or 1 where it was held back) and ``w_j = f_{j+1} ... f_n``::

    argmin_beta  sum_j w_j ||y_j - h_j beta||^2 + w_0 ||beta - beta0||^2_{P0^-1}
                 + rho sum_{i: prior added at call i} w_i ||beta||^2

``P0^-1 beta0`` is ``H0^T T0`` and ``P0^-1 = H0^T H0 + lam I`` (the LSQI start, lam > 0), so the
reference starts from the rows of the initial chunk and ``sqrt(lam) I``. ``rho`` and the calls at which
the prior is added are those of the library (``RecursiveLeastSquares.prior_period``,
``prior_precision``); with the old formulation (no prior) rho = 0.

Data: ``gaussian`` rows h ~ N(0, I_L); ``sigmoid`` rows h = sigmoid(W x + b) of a random hidden layer
(``RandomHiddenLayer(5, L, seed=0)``) on x ~ U[-1, 1]^5, strongly collinear; ``lowrank``: the same
layer with 3 of the 5 inputs held at 1 (the robot's all-clear ranges), so that most directions of
P are never excited. Targets drift slowly (period 10^5 rows), so forgetting has something to track.
L = 50, N0 = 2L, alpha = 1.

``--candidates`` runs instead the formulations that were compared before choosing the library's
(docs/oselm.md, "Choosing the forgetting formulation"), as bare kernels without input validation.

Run:  python benchmarks/rls_soak.py [--updates 1000000] [--json PATH]
Old formulation (same script, the library of another commit):
      git archive COMMIT torchrl_rnql | tar -x -C /tmp/old && PYTHONPATH=/tmp/old python benchmarks/rls_soak.py
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import platform
import statistics
import sys
import time

import torch

import torchrl_rnql
from torchrl_rnql.oselm import PerActionRLS, RandomHiddenLayer, RecursiveLeastSquares

F64 = torch.float64
L_DEFAULT, D_IN, M_OUT, N_ACTIONS, ALPHA = 50, 5, 2, 3, 1.0
BLOCK = 10_000


# ----------------------------------------------------------------------------------------- data
class Stream:
    """Rows and drifting targets in blocks, reproducible from a seed."""

    def __init__(self, kind: str, L: int, m: int, seed: int = 0):
        self.kind, self.L, self.m = kind, L, m
        self.g = torch.Generator().manual_seed(seed)
        self.t = 0
        if kind in ("sigmoid", "lowrank"):
            self.layer = RandomHiddenLayer(D_IN, L, seed=seed)
            self.wa = torch.randn(D_IN, m, generator=self.g, dtype=F64)
            self.wb = torch.randn(D_IN, m, generator=self.g, dtype=F64)
        elif kind == "gaussian":
            self.wa = torch.randn(L, m, generator=self.g, dtype=F64)
            self.wb = torch.randn(L, m, generator=self.g, dtype=F64)
        else:
            raise ValueError(f"unknown data kind {kind!r}")

    def next(self, n: int):
        t = torch.arange(self.t, self.t + n, dtype=F64).unsqueeze(1)
        self.t += n
        phase = 2 * math.pi * t / 1e5
        if self.kind in ("sigmoid", "lowrank"):
            x = torch.rand(n, D_IN, generator=self.g, dtype=F64) * 2 - 1
            if self.kind == "lowrank":
                x[:, 2:] = 1.0  # like the robot's all-clear ranges: 3 of the 5 inputs never move
            H = self.layer(x)
            Y = torch.sin((x @ self.wa) * torch.cos(phase) + (x @ self.wb) * torch.sin(phase))
        else:
            H = torch.randn(n, self.L, generator=self.g, dtype=F64)
            Y = (H @ self.wa) * torch.cos(phase) + (H @ self.wb) * torch.sin(phase)
        return H, Y + 0.1 * torch.randn(n, self.m, generator=self.g, dtype=F64)


# ------------------------------------------------------------------------------------ reference
class Reference:
    """The weighted batch solution by incremental QR of ``[rows | targets]`` (the square root of the
    information matrix, never formed), for one covariance and its output columns."""

    def __init__(self, H0, T0, lam: float):
        L = H0.shape[1]
        A = torch.cat([torch.cat([H0, T0], 1),
                       torch.cat([math.sqrt(lam) * torch.eye(L, dtype=F64), torch.zeros(L, T0.shape[1], dtype=F64)], 1)])
        self.L, self.m = L, T0.shape[1]
        self.R = torch.linalg.qr(A, mode="r").R

    def add(self, H, Y, f, extra):
        """Calls ``j = 0..k-1`` (one row each) with forgetting ``f[j]``; ``extra`` lists ``(j, rows)``:
        prior rows (target 0) added at the end of call ``j``, after its forgetting."""
        logf = torch.log(torch.tensor(f, dtype=F64))
        # weight of call j at the end of the block: prod_{i > j} f_i; the old R: prod_i f_i
        after = torch.flip(torch.cumsum(torch.flip(logf, [0]), 0), [0]) - logf
        w = torch.exp(0.5 * after)
        blocks = [self.R * math.exp(0.5 * float(logf.sum())), torch.cat([H, Y], 1) * w.unsqueeze(1)]
        for j, rows in extra:
            blocks.append(torch.cat([rows, torch.zeros(rows.shape[0], self.m, dtype=F64)], 1) * float(w[j]))
        self.R = torch.linalg.qr(torch.cat(blocks), mode="r").R

    def beta(self):
        L = self.L
        return torch.linalg.solve_triangular(self.R[:L, :L], self.R[:L, L:], upper=True)


# --------------------------------------------------------------------------- what is being soaked
class Library:
    """The library's RecursiveLeastSquares (shared) or PerActionRLS (per action), through the
    validated public API. Works with the old formulation (a trace cap) too."""

    def __init__(self, path, L, lf, H0, T0):
        self.path = path
        if path == "per_action":
            self.model = PerActionRLS(T0.shape[1], L, forgetting=lf)
            self.columns = list(self.model.columns)
        else:
            self.model = RecursiveLeastSquares(L, forgetting=lf)
            self.columns = [self.model]
        self.beta, self.lam = self.model.initialize(H0, T0, alpha=ALPHA)
        state = self.columns[0].get_extra_state()
        self.legacy = "trace_cap" in state
        self.formulation = "trace cap (old)" if self.legacy else "regularised"
        self.lf, self.L = lf, L
        self.eye = torch.eye(L, dtype=F64)

    def route(self, action):
        return action if self.path == "per_action" else 0

    def call(self, h, Y, action_t, y_t):
        """One update; returns (seconds in the update call, forgetting held back?, prior rows or None)."""
        col = self.columns[self.route(int(action_t) if action_t is not None else 0)]
        held = False
        if self.legacy and self.lf < 1:
            held = float(col.P.diagonal().sum()) > col.get_extra_state()["trace_cap"]
        if self.path == "per_action":
            t0 = time.perf_counter()
            self.model.update_taken(self.beta, h, action_t, y_t)
        else:
            t0 = time.perf_counter()
            self.model.update(self.beta, h, Y)
        dt = time.perf_counter() - t0
        prior = None
        if not self.legacy and col.prior_period and col.get_extra_state()["since_prior"] == 0:
            rho = col.prior_period * (1 - self.lf) * col.prior_precision
            prior = math.sqrt(rho) * self.eye
        return dt, held, prior

    def P(self, a):
        return self.columns[a].P

    def beta_of(self, a):
        return self.beta[:, a : a + 1] if self.path == "per_action" else self.beta


def soak(kind: str, lf: float, path: str, updates: int, L: int, seed: int = 0, make=None):
    """One soak of ``updates`` one-row updates; returns a dict of results (see the module docstring)."""
    torch.manual_seed(seed)
    m = N_ACTIONS if path == "per_action" else M_OUT
    stream = Stream(kind, L, m, seed)
    H0, T0 = stream.next(2 * L)
    sub = (make or Library)(path, L, lf, H0, T0)
    lam = sub.lam
    assert lam > 0, "the reference assumes an active LSQI constraint (P0^-1 = H0^T H0 + lam I)"
    ncols = N_ACTIONS if path == "per_action" else 1
    refs = [Reference(H0, T0[:, a : a + 1] if path == "per_action" else T0, lam) for a in range(ncols)]
    gen = torch.Generator().manual_seed(seed + 1)
    checkpoints = sorted(set(_checkpoints(updates)))
    res = dict(data=kind, forgetting=lf, path=path, formulation=sub.formulation, L=L, lam=lam, updates=0,
               crashed_at=None, crash=None, held_back=0, checkpoints=[])
    block_us, done = [], 0
    while done < updates:
        n = min(BLOCK, updates - done, checkpoints[0] - done)  # a block ends at each checkpoint
        H, Y = stream.next(n)
        actions = torch.randint(0, N_ACTIONS, (n,), generator=gen) if path == "per_action" else None
        y = Y.gather(1, actions.unsqueeze(1)).squeeze(1) if path == "per_action" else None
        acc = [dict(rows=[], f=[], extra=[]) for _ in range(ncols)]
        elapsed, ok = 0.0, 0
        for i in range(n):
            a = int(actions[i]) if path == "per_action" else 0
            try:
                dt, held, prior = sub.call(H[i : i + 1], Y[i : i + 1],
                                           None if actions is None else actions[i : i + 1],
                                           None if y is None else y[i : i + 1])
            except (ValueError, RuntimeError) as err:
                res["crashed_at"], res["crash"] = done + i + 1, str(err)
                break
            elapsed += dt
            ok += 1
            res["held_back"] += int(held)
            c = acc[sub.route(a)]
            c["rows"].append(i)
            c["f"].append(1.0 if held else lf)
            if prior is not None:
                c["extra"].append((len(c["rows"]) - 1, prior))
        if ok:
            block_us.append(elapsed / ok * 1e6)
        for a, (ref, c) in enumerate(zip(refs, acc)):
            if c["rows"]:
                idx = torch.tensor(c["rows"], dtype=torch.long)
                ref.add(H[idx], y[idx].unsqueeze(1) if path == "per_action" else Y[idx], c["f"], c["extra"])
        done += ok
        res["updates"] = done
        while checkpoints and checkpoints[0] <= done:
            checkpoints.pop(0)
            res["checkpoints"].append(_measure(done, sub, refs))
        if res["crashed_at"] is not None:
            res["checkpoints"].append(_measure(done, sub, refs))
            break
    cps = [c for c in res["checkpoints"] if not math.isnan(c["asym"])] or res["checkpoints"]
    res.update(
        asym=max((c["asym"] for c in cps), default=math.nan),
        min_eig=min((c["min_eig"] for c in cps), default=math.nan),
        max_eig=max((c["max_eig"] for c in cps), default=math.nan),
        cholesky_ok=all(c["cholesky"] for c in res["checkpoints"]),
        beta_err=max((c["beta_err"] for c in cps), default=math.nan),
        held_back_fraction=res["held_back"] / max(res["updates"], 1),
        us_per_update=statistics.median(block_us) if block_us else math.nan,
    )
    return res


def _measure(done, sub, refs):
    asym, mn, mx, chol, err = 0.0, math.inf, 0.0, True, 0.0
    for a, ref in enumerate(refs):
        P = sub.P(a)
        if not bool(torch.isfinite(P).all()):
            return dict(n=done, asym=math.nan, min_eig=math.nan, max_eig=math.nan, cholesky=False, beta_err=math.nan)
        scale = float(P.abs().max())
        asym = max(asym, float((P - P.mT).abs().max()) / scale)
        eig = torch.linalg.eigvalsh(0.5 * (P + P.mT))
        mn, mx = min(mn, float(eig[0])), max(mx, float(eig[-1]))
        chol = chol and int(torch.linalg.cholesky_ex(P)[1]) == 0
        ref_b = ref.beta()
        err = max(err, float((sub.beta_of(a) - ref_b).norm() / ref_b.norm()))
    return dict(n=done, asym=asym, min_eig=mn, max_eig=mx, cholesky=chol, beta_err=err)


def _checkpoints(updates):
    """10^3, 10^4, ..., and every tenth of the run, each moved by 17 updates so that P is also seen
    between the additions of the prior (every K <= L = 50 calls), where it is not freshly symmetrised;
    and the last update."""
    step = max(updates // 10, 1)
    cps = [10**k for k in range(3, 7) if 10**k < updates] + list(range(step, updates, step))
    return sorted({c + 17 for c in cps if c + 17 < updates} | {updates})


# ----------------------------------------------------------------------------------- candidates
class Candidate:
    """A bare one-row kernel (no input validation) on its own P (or square root S) and beta."""

    name = "?"

    def __init__(self, path, L, lf, H0, T0):
        assert path == "shared", "candidates run on the shared covariance"
        self.rls = RecursiveLeastSquares(L, forgetting=lf)
        beta, self.lam = self.rls.initialize(H0, T0, alpha=ALPHA)
        self.beta = beta
        self.P_ = self.rls.P.clone()
        self.lf, self.L = lf, L
        self.eye = torch.eye(L, dtype=F64)
        self.trace_cap = 100.0 * float(self.P_.diagonal().sum())
        self.formulation = self.name
        self.setup()

    def setup(self):
        pass

    def route(self, action):
        return 0

    def P(self, a):
        return self.P_

    def beta_of(self, a):
        return self.beta

    def call(self, h, Y, action_t, y_t):
        t0 = time.perf_counter()
        held, prior = self.step(h[0], Y[0])
        dt = time.perf_counter() - t0
        if not bool(torch.isfinite(self.beta).all()):
            raise ValueError("beta is not finite")
        return dt, held, prior

    @staticmethod
    def _check(d, q, lf):
        if not (q >= -1024 * 2.2e-16 * (lf + abs(q)) and math.isfinite(d)):
            raise ValueError(f"lambda_f + h^T P h = {d}")


class Conventional(Candidate):
    name = "conventional (P - g g^T) / lambda_f"
    cap = False

    def step(self, h, y):
        P, lf = self.P_, self.lf
        held = self.cap and float(P.diagonal().sum()) > self.trace_cap
        f = 1.0 if held else lf
        Ph = torch.mv(P, h)
        q = float(torch.dot(h, Ph))
        d = f + q
        self._check(d, q, f)
        err = y - h @ self.beta
        g = Ph * (1.0 / math.sqrt(d))
        P.addr_(g, g, alpha=-1.0)
        if f != 1.0:
            P.div_(f)
        self.beta.addr_(Ph, err, alpha=1.0 / d)
        return held, None


class TraceCap(Conventional):
    name = "conventional + trace cap (old)"
    cap = True


class Symmetric(Candidate):
    name = "exactly symmetric (P - outer(g, g)) / lambda_f"

    def step(self, h, y):
        P, lf = self.P_, self.lf
        Ph = torch.mv(P, h)
        q = float(torch.dot(h, Ph))
        d = lf + q
        self._check(d, q, lf)
        err = y - h @ self.beta
        g = Ph * (1.0 / math.sqrt(d))
        P.sub_(torch.outer(g, g)).div_(lf)
        self.beta.addr_(Ph, err, alpha=1.0 / d)
        return False, None


class Joseph(Candidate):
    name = "Joseph form (I - k h^T) P (I - k h^T)^T + lambda_f k k^T"

    def step(self, h, y):
        P, lf = self.P_, self.lf
        Ph = torch.mv(P, h)
        q = float(torch.dot(h, Ph))
        d = lf + q
        self._check(d, q, lf)
        err = y - h @ self.beta
        k = Ph / d
        A = self.eye - torch.outer(k, h)
        Pn = (A @ P @ A.mT).add_(torch.outer(k, k), alpha=lf).div_(lf)
        P.copy_(torch.add(Pn, Pn.mT).mul_(0.5))
        self.beta.addr_(k, err)
        return False, None


class SquareRoot(Candidate):
    name = "square root (Potter): S <- (S - a S f f^T) / sqrt(lambda_f)"

    def setup(self):
        self.S = torch.linalg.cholesky(self.P_)

    def P(self, a):
        return self.S @ self.S.mT

    def step(self, h, y):
        S, lf = self.S, self.lf
        f = S.mT @ h
        q = float(torch.dot(f, f))
        d = lf + q
        self._check(d, q, lf)
        err = y - h @ self.beta
        u = S @ f  # = P h
        a = 1.0 / (d + math.sqrt(lf * d))
        S.addr_(u, f, alpha=-a)
        if lf != 1.0:
            S.div_(math.sqrt(lf))
        self.beta.addr_(u, err, alpha=1.0 / d)
        return False, None


class CyclicPrior(Candidate):
    name = "regularised, one prior row sqrt(L (1 - lambda_f) delta) e_k per call"

    def setup(self):
        self.k = 0
        self.rho = self.L * (1 - self.lf) * self.rls.prior_precision

    def step(self, h, y):
        P, lf, b = self.P_, self.lf, self.beta
        Ph = torch.mv(P, h)
        q = float(torch.dot(h, Ph))
        d = lf + q
        self._check(d, q, lf)
        err = y - h @ b
        g = Ph * (1.0 / math.sqrt(d))
        P.sub_(torch.outer(g, g)).div_(lf)
        b.addr_(Ph, err, alpha=1.0 / d)
        k, rho = self.k, self.rho
        if rho > 0:
            col = P[k].clone()  # P e_k (P symmetric)
            dk = 1.0 + rho * float(col[k])
            c = col * math.sqrt(rho / dk)
            P.sub_(torch.outer(c, c))
            b.addr_(col, b[k].clone(), alpha=-rho / dk)
        self.k = (k + 1) % self.L
        row = torch.zeros(1, self.L, dtype=F64)
        row[0, k] = math.sqrt(rho)
        return False, (row if rho > 0 else None)


class Regularised(Candidate):
    name = "regularised, prior rho I every K calls (library)"

    def P(self, a):
        return self.rls.P

    def call(self, h, Y, action_t, y_t):
        rls = self.rls
        t0 = time.perf_counter()
        rls.update_unchecked(self.beta, h, Y)
        dt = time.perf_counter() - t0
        prior = None
        if rls.prior_period and rls.get_extra_state()["since_prior"] == 0:
            prior = math.sqrt(rls.prior_period * (1 - self.lf) * rls.prior_precision) * self.eye
        return dt, False, prior


CANDIDATES = [TraceCap, Conventional, Symmetric, Joseph, SquareRoot, CyclicPrior, Regularised]


def run_candidates(args):
    results = []
    for kind in args.data:
        for lf in args.lambdas:
            for cand in CANDIDATES:
                t0 = time.perf_counter()
                r = soak(kind, lf, "shared", args.updates, args.hidden, make=cand)
                r["wall_s"] = time.perf_counter() - t0
                results.append(r)
                print(table([r]).splitlines()[-1], f"({r['wall_s']:.0f} s)", flush=True)
    return results


# ---------------------------------------------------------------------- timing against a baseline
def load_baseline(directory: str):
    """The ``oselm`` package in ``directory`` (``torchrl_rnql/oselm`` of another commit), imported as
    ``_baseline_oselm`` beside this one, so both are timed in the same process, in alternation."""
    import pathlib
    import types

    name = "_baseline_oselm"
    root = pathlib.Path(directory)
    if (root / "torchrl_rnql" / "oselm").is_dir():
        root = root / "torchrl_rnql" / "oselm"
    pkg = types.ModuleType(name)
    pkg.__path__ = [str(root)]
    sys.modules[name] = pkg
    pending = sorted(f.stem for f in root.glob("*.py") if f.stem != "__init__")
    while pending:  # import in dependency order: retry what failed on a not yet loaded sibling
        progress = False
        for stem in list(pending):
            src = (root / f"{stem}.py").read_text().replace("torchrl_rnql.oselm", name)
            mod = types.ModuleType(f"{name}.{stem}")
            mod.__file__ = str(root / f"{stem}.py")
            try:
                exec(compile(src, mod.__file__, "exec"), mod.__dict__)
            except (ImportError, AttributeError):
                continue
            sys.modules[mod.__name__] = mod
            setattr(pkg, stem, mod)
            pending.remove(stem)
            progress = True
        if not progress:
            raise ImportError(f"cannot load {pending} from {root}")
    return pkg.rls


def timing(args):
    """Per-update cost of this library and the baseline, in alternating blocks (same data, same load)."""
    base = load_baseline(args.baseline)
    import torchrl_rnql.oselm.rls as current

    L, rounds, block = args.hidden, args.rounds, args.block
    g = torch.Generator().manual_seed(0)
    H0, T0 = torch.randn(2 * L, L, generator=g, dtype=F64), torch.randn(2 * L, N_ACTIONS, generator=g, dtype=F64)
    H = torch.randn(block, L, generator=g, dtype=F64)
    Y = torch.randn(block, N_ACTIONS, generator=g, dtype=F64)
    acts = torch.randint(0, N_ACTIONS, (block,), generator=g)
    y = Y[:, 0].clone()
    out = []
    for lf in args.timing_lambdas:
        for path in args.paths:
            def fresh(mod):
                m = mod.PerActionRLS(N_ACTIONS, L, forgetting=lf) if path == "per_action" else mod.RecursiveLeastSquares(L, forgetting=lf)
                beta, _ = m.initialize(H0, T0, alpha=ALPHA)
                return m, beta

            def run_block(state, mod):
                m, beta = state
                if path == "per_action":
                    t0 = time.perf_counter()
                    for i in range(block):
                        m.update_taken(beta, H[i : i + 1], acts[i : i + 1], y[i : i + 1])
                else:
                    t0 = time.perf_counter()
                    for i in range(block):
                        m.update(beta, H[i : i + 1], Y[i : i + 1])
                return (time.perf_counter() - t0) / block * 1e6

            times = {"baseline": [], "current": []}
            for r in range(rounds):
                for label, mod in (("baseline", base), ("current", current)) if r % 2 == 0 else (("current", current), ("baseline", base)):
                    # a fresh model per block: the old formulation crashes within a few thousand
                    # updates at lambda_f < 1, and the cost of an update does not depend on its history
                    times[label].append(run_block(fresh(mod), mod))
            b, c = statistics.median(times["baseline"]), statistics.median(times["current"])
            ratios = sorted(ci / bi for ci, bi in zip(times["current"], times["baseline"]))
            out.append(dict(forgetting=lf, path=path, L=L, baseline_us=b, current_us=c, ratio=c / b,
                            ratio_median_of_pairs=statistics.median(ratios), rounds=rounds, block=block))
            print(f"| {lf} | {path} | {b:.1f} | {c:.1f} | {c / b:.2f} | {statistics.median(ratios):.2f} |", flush=True)
    return out


def timing_table(rows):
    lines = ["| lambda_f | covariance | baseline us/update | current us/update | ratio of medians | median of paired ratios |",
             "|---|---|---:|---:|---:|---:|"]
    lines += [f"| {r['forgetting']} | {r['path']} | {r['baseline_us']:.1f} | {r['current_us']:.1f} | {r['ratio']:.2f} | "
              f"{r['ratio_median_of_pairs']:.2f} |" for r in rows]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- reporting
def _fmt(x, spec=".1e"):
    if x is None:
        return "-"
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return format(x, spec)


def table(results):
    lines = [
        "| data | lambda_f | covariance | formulation | updates | crashed at | max asym | min eig(P) | max eig(P) | Cholesky | max beta err | held back | us/update |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['data']} | {r['forgetting']} | {r['path']} | {r['formulation']} | {r['updates']:,} | "
            f"{'-' if r['crashed_at'] is None else format(r['crashed_at'], ',')} | {_fmt(r['asym'])} | "
            f"{_fmt(r['min_eig'])} | {_fmt(r['max_eig'])} | {'ok' if r['cholesky_ok'] else 'FAILS'} | {_fmt(r['beta_err'])} | "
            f"{r['held_back_fraction']:.4f} | {_fmt(r['us_per_update'], '.1f')} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=1_000_000)
    parser.add_argument("--lambdas", type=float, nargs="+", default=[0.999, 0.99])
    parser.add_argument("--data", nargs="+", default=["gaussian", "sigmoid"], choices=["gaussian", "sigmoid", "lowrank"])
    parser.add_argument("--paths", nargs="+", default=["shared", "per_action"], choices=["shared", "per_action"])
    parser.add_argument("--hidden", type=int, default=L_DEFAULT, help="L")
    parser.add_argument("--candidates", action="store_true", help="compare the candidate formulations instead")
    parser.add_argument("--baseline", metavar="DIR",
                        help="time this library against the oselm package in DIR instead of soaking (e.g. "
                             "git archive HEAD torchrl_rnql/oselm | tar -x -C /tmp/old; --baseline /tmp/old)")
    parser.add_argument("--timing-lambdas", type=float, nargs="+", default=[1.0, 0.999, 0.99])
    parser.add_argument("--rounds", type=int, default=20, help="with --baseline: alternating blocks per library")
    parser.add_argument("--block", type=int, default=1000, help="with --baseline: updates per block")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, 1 thread; "
          f"library: {os.path.dirname(torchrl_rnql.__file__)}", flush=True)
    if args.baseline:
        rows = timing(args)
        print()
        print(timing_table(rows))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(dict(argv=sys.argv, torch=torch.__version__, timing=rows), fh, indent=1)
        return 0
    if args.candidates:
        results = run_candidates(args)
    else:
        results = []
        for kind in args.data:
            for lf in args.lambdas:
                for path in args.paths:
                    t0 = time.perf_counter()
                    r = soak(kind, lf, path, args.updates, args.hidden)
                    r["wall_s"] = time.perf_counter() - t0
                    results.append(r)
                    print(table([r]).splitlines()[-1], f"({r['wall_s']:.0f} s)", flush=True)
    print()
    print(table(results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(argv=sys.argv, torch=torch.__version__, results=results), fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
