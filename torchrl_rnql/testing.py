"""Numerical tolerances that follow from the conditioning: the one rule of the project's tests, for yours too.

A backward-stable solve of an order-``n`` system whose matrix has condition number ``cond`` returns an
``x`` with ``||x - x*|| / ||x*|| <= c * n * cond * eps`` (Higham, *Accuracy and Stability of Numerical
Algorithms*, ch. 7 and 9-10; ``c`` a modest constant). A test that compares two computations of the
same quantity (recursive with batch least squares, ``P`` with the inverse of its Gram matrix, LSQI
with a ridge or pseudo-inverse solve, a batched learner with a single one where they are not bit for
bit the same) bounds their difference by ``tolerance(cond, n)``, with ``cond`` computed from the
problem it actually solves (``cond(A)``: the regularised Gram matrix, ``H`` or ``P``), not by a fixed
``1e-8``: so it passes on any x86-64 BLAS kernel (Intel Xeon, AMD EPYC; any ``OPENBLAS_CORETYPE``) and
still fails a wrong answer, whose error is not a multiple of ``eps``.

``FACTOR`` = 16 is ``c``, with room: the recursive updates of tests/test_oselm.py measured
0.16-0.9 ``cond * eps`` on AMD EPYC (``n`` = 20 leaves a ratio error / tolerance below 0.003 there).
Bit-identical results are checked with ``torch.equal``, not with this; tolerances on physical
quantities or statistics have nothing to do with rounding and do not use it either.

``RNQL_NUMERICS_LOG=path`` appends one JSON line per check (test, what, error, tolerance, ratio):
how the measured ratios in the report were taken.
"""
from __future__ import annotations

import os

import torch

__all__ = ["EPS64", "FACTOR", "assert_rel_close", "cond", "rel_err", "tolerance"]

EPS64 = torch.finfo(torch.float64).eps
FACTOR = 16.0


def cond(A: torch.Tensor) -> float:
    """The 2-norm condition number of ``A`` (the largest over a batch ``[..., n, n]``), in float64."""
    return float(torch.linalg.cond(A.detach().to(torch.float64)).max())


def tolerance(cond: float, n: int = 1, *, eps: float = EPS64, factor: float = FACTOR) -> float:
    """``factor * n * cond * eps``: the relative error a backward-stable computation of an order-``n``
    problem of condition number ``cond`` may have (``eps``: the unit roundoff's dtype, float64's by default)."""
    return factor * n * float(cond) * eps


def rel_err(got: torch.Tensor, want: torch.Tensor) -> float:
    """``||got - want|| / ||want||`` (Frobenius norms, over the whole tensor)."""
    got, want = got.detach().to(torch.float64), want.detach().to(torch.float64)
    return float((got - want).norm() / want.norm())


def assert_rel_close(got: torch.Tensor, want: torch.Tensor, cond: float, n: int = 1, *, what: str = "",
                     eps: float = EPS64, factor: float = FACTOR, scale: float | None = None) -> float:
    """Assert ``||got - want|| <= tolerance(cond, n) * ||want||`` (``* scale`` in place of ``||want||``
    where ``want`` is zero, or where the error is relative to another quantity); return error / tolerance."""
    assert got.shape == want.shape, f"{what or 'result'}: shape {tuple(got.shape)}, expected {tuple(want.shape)}"
    got, want = got.detach().to(torch.float64), want.detach().to(torch.float64)
    norm = float(want.norm()) if scale is None else float(scale)
    err = float((got - want).norm()) / norm
    tol = tolerance(cond, n, eps=eps, factor=factor)
    _log(what, err, tol, cond, n)
    assert err <= tol, (f"{what or 'result'}: relative error {err:.3g} > {tol:.3g} = {factor:g} * {n} * cond "
                        f"{cond:.3g} * eps {eps:.3g} (ratio {err / tol:.3g})")
    return err / tol


def _log(what, err, tol, cond, n):
    path = os.environ.get("RNQL_NUMERICS_LOG")
    if path:
        from torchrl_rnql.experiments.jsonlines import append_record

        test = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" ", 1)[0]
        append_record(path, dict(test=test, what=what, err=err, tol=tol, cond=cond, n=n, ratio=err / tol))
