"""Least squares under a quadratic inequality constraint (LSQI, paper eq. 13 and 21-31).

``min ||H beta - T||_F`` subject to ``||beta||_F <= alpha``, solved by SVD and the secular equation.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor

from torchrl_rnql.oselm._checks import as_float_matrix

__all__ = ["lsqi", "secular_equation", "solve_secular_equation", "rank_revealing_svd"]


def secular_equation(lam: float, s: Tensor, c: Tensor) -> float:
    """``phi(lam) = sum_i c_i / (s_i^2 + lam)^2`` with ``c_i = s_i^2 ||b~_i||^2`` (paper eq. 27; docs/oselm.md).

    ``phi(lam)`` is ``||beta(lam)||_F^2`` for the ridge solution
    ``beta(lam) = (H^T H + lam I)^-1 H^T T``; it decreases strictly on ``lam >= 0``.
    """
    return float((c / (s * s + lam) ** 2).sum())


def solve_secular_equation(s: Tensor, c: Tensor, alpha: float, *, rtol: float = 1e-13, max_iter: int = 200) -> float:
    """The unique ``lam* > 0`` with ``phi(lam*) = alpha^2`` (paper eq. 27-31).

    Newton's method on ``f(lam) = 1/sqrt(phi(lam)) - 1/alpha``, which is increasing and nearly
    linear, safeguarded by bisection on the bracket ``[0, sqrt(r) max_i sqrt(c_i) / alpha]``
    (``f <= 0`` at the left end because the constraint is active, ``f >= 0`` at the right end).
    Every iterate stays in the bracket and the bracket shrinks, so the solver always terminates.
    Requires ``phi(0) > alpha^2``.
    """
    s = s.to(torch.float64).cpu()
    c = c.to(torch.float64).cpu()
    s2 = s * s
    lo = 0.0
    hi = math.sqrt(len(s)) * float(c.sqrt().max()) / alpha
    inv_alpha = 1.0 / alpha
    lam = 0.0
    for _ in range(max_iter):
        d = s2 + lam
        phi = float((c / d**2).sum())
        f = 1.0 / math.sqrt(phi) - inv_alpha
        if abs(f) <= rtol * inv_alpha:
            return lam
        if f < 0:
            lo = lam
        else:
            hi = lam
        # f'(lam) = phi^{-3/2} sum_i c_i / (s_i^2 + lam)^3
        fprime = float((c / d**3).sum()) / phi**1.5
        step = lam - f / fprime if fprime > 0 else math.nan
        lam = step if lo < step < hi else 0.5 * (lo + hi)
        if hi - lo <= 1e-15 * max(hi, 1e-300):
            return lam
    return lam


def lsqi(H: Tensor, T: Tensor, alpha: float, *, rcond: Optional[float] = None) -> Tuple[Tensor, float]:
    """Least squares with a quadratic inequality constraint (paper eq. 13).

    Minimise ``||H beta - T||_F`` subject to ``||beta||_F <= alpha``:

    * SVD ``H = U S V^T`` with numerical rank ``r``; ``b~ = U^T T``;
    * the minimum-norm least-squares solution ``y_i = b~_i / s_i``; if ``||y||_F <= alpha`` the
      constraint is inactive and that is the answer, with ``lam = 0`` (the pinv solution);
    * otherwise ``lam*`` solves the secular equation ``phi(lam) = alpha^2`` and
      ``beta = V diag(s_i / (s_i^2 + lam*)) b~ = (H^T H + lam* I)^-1 H^T T``.

    Works for ``N < L`` and for rank-deficient ``H``.

    Args:
        H: hidden-layer matrix ``(N, L)``.
        T: targets ``(N, m)`` or ``(N,)``.
        alpha: the bound on ``||beta||_F``; must be positive and finite.

    Keyword Args:
        rcond: relative cut-off for the numerical rank (default ``max(N, L) * eps``).

    Returns:
        ``(beta, lam)``: ``beta`` of shape ``(L, m)`` (or ``(L,)`` for 1-D ``T``) in ``H``'s dtype,
        and the Lagrange multiplier ``lam`` (0.0 when the constraint is inactive).
    """
    alpha = float(alpha)
    if not math.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"alpha must be a positive finite number, got {alpha!r}")
    vector_target = isinstance(T, Tensor) and T.ndim == 1
    H = as_float_matrix(H, "H")
    T = as_float_matrix(T.unsqueeze(1) if vector_target else T, "T")
    if T.shape[0] != H.shape[0]:
        raise ValueError(f"H has {H.shape[0]} rows but T has {T.shape[0]}")
    U, s, Vh, b = rank_revealing_svd(H, T, rcond)
    c = (s.unsqueeze(1) * b).pow(2).sum(1)  # ||s_i b~_i||^2
    y_norm2 = float((b / s.unsqueeze(1)).pow(2).sum())
    if y_norm2 <= alpha * alpha:
        lam = 0.0
    else:
        lam = solve_secular_equation(s, c, alpha)
    beta = Vh.mT @ ((s / (s * s + lam)).unsqueeze(1) * b)
    beta = beta.to(H.dtype)
    return (beta.squeeze(1) if vector_target else beta), lam


def rank_revealing_svd(H: Tensor, T: Tensor, rcond: Optional[float]):
    """Thin SVD of H in float64, truncated to the numerical rank, and ``b~ = U_r^T T``."""
    H64 = H.to(torch.float64)
    U, s, Vh = torch.linalg.svd(H64, full_matrices=False)
    if rcond is None:
        rcond = max(H.shape) * torch.finfo(torch.float64).eps
    keep = s > rcond * s[0] if s.numel() else s > 0
    r = int(keep.sum())
    if r == 0:
        raise ValueError("H is zero: no direction to fit")
    U, s, Vh = U[:, :r], s[:r], Vh[:r]
    b = U.mT @ T.to(torch.float64)
    return U, s, Vh, b


# --------------------------------------------------------------------------------------------
