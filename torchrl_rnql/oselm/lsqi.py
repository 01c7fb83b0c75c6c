"""Least squares under a quadratic inequality constraint (LSQI, paper eq. 13 and 21-31).

``min ||H beta - T||_F`` subject to ``||beta||_F <= alpha``, solved by SVD and the secular equation.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional, Tuple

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

    ``phi`` is evaluated as ``||w||^2 / kappa^2`` with ``w_i = kappa sqrt(c_i) / (s_i^2 + lam)`` and
    ``kappa = max(lam, max_i s_i^2)``, which neither overflows nor underflows however large ``lam``
    gets, so a tiny ``alpha`` (``lam*`` near 1e300) is solved as accurately as an ordinary one.
    Raises ``ValueError`` when ``lam*`` would lie beyond float64's range.
    """
    alpha = float(alpha)
    if not (alpha > 0.0 and math.isfinite(alpha)):
        raise ValueError(f"alpha must be a positive finite number, got {alpha!r}")
    s = s.to(torch.float64).cpu()
    c = c.to(torch.float64).cpu()
    s2 = s * s
    rc = c.sqrt()
    s2max = float(s2.max())
    lo = 0.0
    hi = math.sqrt(len(s)) * float(rc.max()) / alpha
    inv_alpha = 1.0 / alpha
    if not (math.isfinite(hi) and math.isfinite(inv_alpha)) or hi <= 0.0:
        raise ValueError(
            f"alpha = {alpha!r} is too small for these data: the LSQI multiplier lam* (about "
            f"{float(rc.norm())} / alpha) is beyond float64's range"
        )

    def f_and_slope(lam: float) -> Tuple[float, float]:
        d = s2 + lam
        phi = float((c / d**2).sum())
        if 1e-300 < phi < math.inf:  # the direct formula, where it neither overflows nor underflows
            # f'(lam) = phi^{-3/2} sum_i c_i / (s_i^2 + lam)^3
            fprime = float((c / d**3).sum()) / phi**1.5
            if math.isfinite(fprime):
                return 1.0 / math.sqrt(phi) - inv_alpha, fprime
        kappa = max(lam, s2max)
        t = kappa / d
        w = rc * t
        nw = float(w.norm())
        # f = kappa / ||w|| - 1/alpha;  f' = sum_i w_i^2 t_i / ||w||^3
        return kappa / nw - inv_alpha, float((w * w * t).sum()) / nw**3

    lam = 0.0
    for _ in range(max_iter):
        f, fprime = f_and_slope(lam)
        if abs(f) <= rtol * inv_alpha:
            return lam
        if f < 0:
            lo = lam
        else:
            hi = lam
        step = lam - f / fprime if fprime > 0 else math.nan
        lam = step if lo < step < hi else 0.5 * (lo + hi)
        if hi - lo <= 1e-15 * max(hi, 1e-300):
            return lam
    return lam


class _Solution(NamedTuple):
    """An LSQI solution and what the sequential phase needs of it (scaled to avoid over/underflow).

    ``s = s_hat 2^e`` (``e = 0`` unless ``s[0]`` is beyond ``2^+-60``), ``lam = lam_hat 4^e``; ``beta`` and ``lam`` are in
    the caller's units (float64).
    """

    Vh: Tensor
    s_hat: Tensor
    e: int
    lam_hat: float
    lam: float
    beta: Tensor


def _ldexp(x: Tensor, e: int) -> Tensor:
    """``x * 2^e`` in two halves, so that ``2^e`` itself never overflows when the product does not."""
    half = e // 2
    return x * (2.0**half) * (2.0 ** (e - half)) if abs(e) > 1000 else x * (2.0**e)


def _exponent(x: float) -> int:
    """The power of two that brings ``x`` near 1; 0 (no scaling, so the arithmetic is that of an
    unscaled solve, bit for bit) when ``x`` is 0 or already within ``2^+-60``."""
    return 0 if x == 0.0 or 2.0**-60 <= x <= 2.0**60 else math.frexp(x)[1]


def _lsqi_solve(H: Tensor, T: Tensor, alpha: Optional[float], rcond: Optional[float] = None) -> _Solution:
    """LSQI (``alpha`` given) or the minimum-norm least-squares solution (``alpha=None``) of validated
    2-D inputs. Where the largest singular value or the largest target is beyond ``2^+-60``, the
    solve runs on copies scaled by powers of two (exact) that bring them near 1: ``H * 1e-200``, ``T * 1e300`` or
    ``alpha = 1e-300`` give the answer they should, or a ``ValueError`` that says which quantity leaves
    float64's range. ``lam`` is invariant under the scaling (docs/oselm.md)."""
    t_max = float(T.abs().max())
    et = _exponent(t_max)
    U, s, Vh, b = rank_revealing_svd(H, _ldexp(T.to(torch.float64), -et), rcond)
    e = _exponent(float(s[0]))
    s_hat = _ldexp(s, -e)
    lam_hat = 0.0
    if alpha is not None and t_max > 0.0:
        try:
            alpha_hat = math.ldexp(alpha, e - et)  # the bound in the scaled units
        except OverflowError:
            alpha_hat = math.inf
        y_norm2 = float((b / s_hat.unsqueeze(1)).pow(2).sum())
        if y_norm2 > alpha_hat * alpha_hat:
            c = (s_hat.unsqueeze(1) * b).pow(2).sum(1)
            try:
                lam_hat = solve_secular_equation(s_hat, c, alpha_hat) if alpha_hat > 0.0 else math.inf
            except ValueError:
                lam_hat = math.inf
            if not math.isfinite(lam_hat):
                raise ValueError(
                    f"alpha = {alpha!r} is too small for these data (max |T| = {t_max:.3e}, largest singular "
                    f"value of H = {float(s[0]):.3e}): the LSQI multiplier lam* is beyond float64's range"
                )
    coef = (s_hat / (s_hat * s_hat + lam_hat)).unsqueeze(1) * b
    beta = _ldexp(Vh.mT @ coef, et - e)
    if not bool(torch.isfinite(beta).all()):
        raise ValueError(
            f"the least-squares solution overflows float64 (max |T| = {t_max:.3e}, smallest kept singular "
            f"value of H = {float(s[-1]):.3e}); pass a smaller alpha"
        )
    try:
        lam = math.ldexp(lam_hat, 2 * e)
    except OverflowError:
        raise ValueError(
            f"the LSQI multiplier lam* overflows float64 (largest singular value of H = {float(s[0]):.3e}); "
            "rescale H"
        ) from None
    return _Solution(Vh, s_hat, e, lam_hat, lam, beta)


def lsqi(H: Tensor, T: Tensor, alpha: float, *, rcond: Optional[float] = None) -> Tuple[Tensor, float]:
    """Least squares with a quadratic inequality constraint (paper eq. 13).

    Minimise ``||H beta - T||_F`` subject to ``||beta||_F <= alpha``:

    * SVD ``H = U S V^T`` with numerical rank ``r``; ``b~ = U^T T``;
    * the minimum-norm least-squares solution ``y_i = b~_i / s_i``; if ``||y||_F <= alpha`` the
      constraint is inactive and that is the answer, with ``lam = 0`` (the pinv solution);
    * otherwise ``lam*`` solves the secular equation ``phi(lam) = alpha^2`` and
      ``beta = V diag(s_i / (s_i^2 + lam*)) b~ = (H^T H + lam* I)^-1 H^T T``.

    Works for ``N < L`` and for rank-deficient ``H``. ``H`` and ``T`` are rescaled by powers of two
    internally, so their scale (``H * 1e-200``, ``T * 1e300``) and a tiny ``alpha`` (``1e-300``) cost
    no accuracy; a ``lam*`` that cannot be represented (``H * 1e-200`` makes it about ``1e-400``)
    underflows to 0.0 or raises ``ValueError`` when it would overflow.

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
    sol = _lsqi_solve(H, T, alpha, rcond)
    beta = sol.beta.to(H.dtype)
    return (beta.squeeze(1) if vector_target else beta), sol.lam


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
