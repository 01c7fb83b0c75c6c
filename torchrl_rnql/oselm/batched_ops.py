"""The one implementation of each step of the math core, with a leading learner (or covariance) dimension.

Learner ``n``'s result does not depend on ``N``. Used by :mod:`torchrl_rnql.oselm.batched` (hidden
layers, Q-values), :class:`~torchrl_rnql.oselm.batched_rls.BatchedRLS` and, at ``N = 1``,
:class:`~torchrl_rnql.oselm.RecursiveLeastSquares` (the covariance updates of eq. 15-16 and the
prior step of regularised forgetting): the single-learner classes are thin views of these functions.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from torchrl_rnql.oselm._checks import SAFETY_TOL

__all__ = ["COVARIANCES", "batched_matvec", "chunk_terms", "per_learner", "positive_int", "prior_step", "rank1_terms"]

COVARIANCES = ("shared", "per_action")
_LANES = 64  # a multiple of every SIMD block torch's CPU kernels use (2 vectors of 8 doubles / 16 floats)


def per_learner(fn, *xs: Tensor) -> Tensor:
    """``fn(*xs)`` for an elementwise ``fn``, computed so that learner ``n``'s result does not depend on ``N``.

    Some of torch's CPU kernels (``sigmoid``, ``pow``) compute whole SIMD blocks with a vectorised
    formula and the last few elements of a tensor with a scalar one, which can differ in the last
    bit: an element's result would depend on its position, hence on the batch size. Here each
    learner's slice (the leading dimension) is padded to a multiple of 64 elements, so every element
    sits in the same lane whatever ``N``. The inputs share one shape ``(N, ...)``.
    """
    N, n = xs[0].shape[0], xs[0][0].numel()
    pad = -n % _LANES
    flat = [x.reshape(N, n) for x in xs]
    if pad:
        flat = [torch.nn.functional.pad(x, (0, pad), value=1.0) for x in flat]
    out = fn(*flat)
    return (out[:, :n] if pad else out).reshape(xs[0].shape)


def batched_matvec(M: Tensor, v: Tensor) -> Tensor:
    """``M @ v`` for ``M (..., r, c)`` and ``v (..., c)``, row by row: ``(M * v[..., None, :]).sum(-1)``.

    Each output entry is one reduction over a contiguous row, the same whatever the batch size.
    """
    return (M * v.unsqueeze(-2)).sum(-1)


def positive_int(value, name: str) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _unsafe(what: str, who) -> ValueError:
    at = "" if who is None else f" for learners {who.tolist() if isinstance(who, Tensor) else list(who)}"
    return ValueError(f"update is numerically unsafe ({what}){at}; nothing changed")


def rank1_terms(P: Tensor, h: Tensor, lf: float, who=None):
    """The terms of the one-row update of eq. 15-16 for ``k`` covariances at once: ``(P h, d, g g^T)``.

    ``P (k, L, L)``, ``h (k, L)`` (or one covariance, ``(L, L)`` and ``(L,)``: the single-learner
    classes' call, with the same bits); ``d = lambda_f + h^T P h`` and ``g = P h / sqrt(d)``, so the update
    is ``P <- (P - g g^T) / lambda_f`` and the gain ``P_new h = P h / d``. ``P`` positive definite
    gives ``h^T P h >= 0``; rounding may make it negative only within ``SAFETY_TOL`` of its scale.
    Anything below, or a non-finite value, raises ``ValueError`` (naming the learners ``who`` where
    given) before anything is written. ``g_i g_j == g_j g_i`` bit for bit: ``P`` stays exactly symmetric.
    Every product is :func:`batched_matvec` or elementwise, so row ``i``'s result does not depend on ``k``.
    """
    Ph = batched_matvec(P, h)
    q = (h * Ph).sum(-1)
    if q.ndim == 0:  # one covariance: the same check on the host, one synchronisation, and the fewest
        qf = float(q)  # tensor ops with the batched bits (torch's sqrt, not the host's: they can differ)
        if not (qf >= -SAFETY_TOL * (lf + abs(qf)) and math.isfinite(qf)):
            raise _unsafe("h^T P h < 0: P is not positive definite along this row, or not finite", who)
        d = lf + q
        g = Ph * d.sqrt().reciprocal()
        return Ph, d, torch.outer(g, g)
    else:
        safe = (q >= -SAFETY_TOL * (lf + q.abs())) & torch.isfinite(q)
        if not bool(safe.all()):
            bad = safe.logical_not().nonzero().flatten()
            raise _unsafe("h^T P h < 0: P is not positive definite along this row, or not finite",
                          None if who is None else torch.as_tensor(who)[bad.cpu()])
    d = lf + q
    g = Ph * (1.0 / d.sqrt()).unsqueeze(-1)
    return Ph, d, g.unsqueeze(-1) * g.unsqueeze(-2)


def chunk_terms(P: Tensor, H: Tensor, lf: float):
    """The Woodbury terms of a chunk of ``m`` rows for ``k`` covariances: ``(K, P_new)`` (eq. 15-16).

    ``P (k, L, L)``, ``H (k, m, L)``: ``S = lambda_f I + H P H^T``, ``K = P H^T S^-1`` and
    ``P_new = (P - K H P) / lambda_f``, symmetrised exactly. ``S``'s Cholesky pivots are ``>= lambda_f``
    when ``P`` is positive definite; a pivot below that (up to rounding) raises ``ValueError``.
    """
    m = H.shape[-2]
    PHt = P @ H.mT
    S = H @ PHt
    scale = S.diagonal(dim1=-2, dim2=-1).abs().amax()
    S.diagonal(dim1=-2, dim2=-1).add_(lf)
    chol, info = torch.linalg.cholesky_ex(S)
    pivot = chol.diagonal(dim1=-2, dim2=-1).amin()
    if bool((info != 0).any()) or not bool(torch.isfinite(scale)) or (
            float(pivot) ** 2 < lf - SAFETY_TOL * m * (lf + float(scale))):
        raise _unsafe("lambda_f I + H P H^T has a pivot below lambda_f: P is not positive definite on these rows", None)
    K = torch.cholesky_solve(PHt.mT, chol).mT  # P H^T S^-1
    P_new = P - K @ PHt.mT
    if lf != 1.0:
        P_new.div_(lf)
    return K, 0.5 * (P_new + P_new.mT)


def prior_step(P: Tensor, b: Tensor, rho: Tensor, who=None):
    """Regularised forgetting's prior step for ``k`` covariances: new ``(P, b)``, nothing written.

    ``P^-1 <- P^-1 + rho I`` and ``b <- b - rho P_new b`` (the prior's pseudo-rows ``sqrt(rho) I``
    with target 0 in one Woodbury step): ``P_new = C (I + rho C^T C)^-1 C^T`` from ``P = C C^T`` (a
    Gram matrix, positive definite by construction), symmetrised exactly. ``P (k, L, L)``, ``b (k, L,
    A)`` or ``(k, L)`` (one column), ``rho (k,)``. The step is rare (once every ``K`` calls of a
    covariance) and runs one covariance at a time on its own copy: BLAS and LAPACK results may
    depend on a matrix's place in memory, and a learner's result must not depend on the others. A
    failed factorisation raises ``ValueError`` naming the learners ``who``.
    """
    out = [_prior_one(P[i].clone(), b[i].clone(), float(rho[i])) for i in range(P.shape[0])]
    bad = [i for i, o in enumerate(out) if o is None]
    if bad:
        raise _unsafe("P is not positive definite or not finite: its Cholesky factorisation failed while "
                      "adding the prior's information", None if who is None else torch.as_tensor(who)[bad])
    return torch.stack([o[0] for o in out]), torch.stack([o[1] for o in out])


def _prior_one(P: Tensor, b: Tensor, rho: float):
    """:func:`prior_step` for one covariance ``P (L, L)`` and ``b (L, A)`` or ``(L,)``; None if it fails."""
    C, info = torch.linalg.cholesky_ex(P)
    M = torch.mm(C.mT, C).mul_(rho)
    M.diagonal().add_(1.0)
    N, info_m = torch.linalg.cholesky_ex(M)  # M >= I: fails only on NaN
    if int(info) != 0 or int(info_m) != 0:
        return None
    Gt = torch.linalg.solve_triangular(N, C.mT, upper=False)
    P_new = torch.mm(Gt.mT, Gt)
    P_new = torch.add(P_new, P_new.mT).mul_(0.5)
    if b.ndim == 2:  # column by column, each as the one-column case computes it
        Pb = torch.stack([batched_matvec(P_new, col) for col in b.mT.contiguous()], -1)
    else:
        Pb = batched_matvec(P_new, b)
    return P_new, b - rho * Pb
