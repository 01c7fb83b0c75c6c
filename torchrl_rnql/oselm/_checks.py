"""Input validation shared by every entry point of the math core (torch only)."""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

__all__ = ["as_float_matrix", "check_finite"]


def as_float_matrix(x, name: str, *, cols: Optional[int] = None) -> Tensor:
    """Return ``x`` as a 2-D floating tensor (a 1-D input is one row); raise ValueError otherwise."""
    if not isinstance(x, Tensor):
        try:
            x = torch.as_tensor(x)
        except Exception as err:  # pragma: no cover - message path
            raise ValueError(f"{name} must be a tensor or array, got {type(x).__name__}") from err
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if x.ndim == 1:
        x = x.unsqueeze(0)
    if x.ndim != 2:
        raise ValueError(f"{name} must be 1-D (one row) or 2-D (rows, features), got shape {tuple(x.shape)}")
    if cols is not None and x.shape[1] != cols:
        raise ValueError(f"{name} must have {cols} columns, got shape {tuple(x.shape)}")
    if x.shape[0] == 0:
        raise ValueError(f"{name} has no rows")
    check_finite(x, name)
    return x


def check_finite(x: Tensor, name: str) -> None:
    """Raise ValueError if ``x`` (2-D) holds NaN or inf.

    The sum of ``x`` is finite exactly when every entry is, barring overflow of the sum itself, and
    one reduction is several times cheaper than ``isfinite(x).all()`` on the per-row hot path; the
    exact elementwise test runs only when the sum is not finite.
    """
    if math.isfinite(float(x.sum())):
        return
    bad_rows = (~torch.isfinite(x)).any(dim=1).nonzero().flatten().tolist()
    if bad_rows:
        raise ValueError(f"{name} contains NaN or inf (rows {bad_rows[:10]}{'...' if len(bad_rows) > 10 else ''})")


# --------------------------------------------------------------------------------------------
