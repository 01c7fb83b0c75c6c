"""Input validation shared by every entry point of the math core (torch only)."""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

__all__ = [
    "SAFETY_TOL", "as_float_matrix", "check_beta", "check_device", "check_finite", "check_spd", "check_state_tensor",
    "check_taken",
]

#: Relative tolerance of the update's safety checks (docs/oselm.md, "Numerics"): a quantity that is
#: non-negative in exact arithmetic (``h^T P h``) may be negative by rounding only within
#: ``SAFETY_TOL * (its scale)``; anything below means ``P`` is not positive definite along ``h``.
SAFETY_TOL = 1024 * torch.finfo(torch.float64).eps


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


def check_beta(beta, num_features: int, name: str = "beta") -> None:
    """Raise ValueError unless ``beta`` is a floating tensor of shape ``(num_features, m)``.

    An integer ``beta`` would have every update truncated when it is written back.
    """
    if not isinstance(beta, Tensor) or beta.ndim != 2 or beta.shape[0] != num_features:
        raise ValueError(
            f"{name} must be a tensor of shape ({num_features}, m), got {getattr(beta, 'shape', type(beta).__name__)}"
        )
    if not beta.is_floating_point():
        raise ValueError(
            f"{name} must be a floating-point tensor, got dtype {beta.dtype}: an integer {name} would "
            "truncate every update"
        )


def check_state_tensor(state_dict, key: str, shape, *, floating: bool = True):
    """The entry ``key`` of a state dict (``None`` if absent), checked before it is loaded: a tensor of
    ``shape``, floating and finite (``floating=False``: an integer scalar); ValueError naming ``key``."""
    if key not in state_dict:
        return None
    value = state_dict[key]
    if not isinstance(value, Tensor) or value.is_floating_point() != floating or value.is_complex():
        kind = "a floating-point" if floating else "an integer"
        raise ValueError(f"{key}: expected {kind} tensor, got {getattr(value, 'dtype', type(value).__name__)}")
    if tuple(value.shape) != tuple(shape):
        raise ValueError(f"{key}: expected shape {tuple(shape)}, got {tuple(value.shape)}")
    if floating and not bool(torch.isfinite(value).all()):
        raise ValueError(f"{key}: contains NaN or inf")
    return value


def check_spd(P: Tensor, name: str, *, rtol: float = 1e-8) -> None:
    """Raise ValueError naming ``name`` unless ``P`` is finite, symmetric (to ``rtol`` of its largest
    entry) and positive definite (its Cholesky factorisation succeeds)."""
    if not bool(torch.isfinite(P).all()):
        raise ValueError(f"{name}: contains NaN or inf")
    scale = float(P.abs().max())
    asym = float((P - P.mT).abs().max())
    if asym > rtol * scale:
        raise ValueError(
            f"{name}: not symmetric (max |P - P^T| = {asym:.3e}, {asym / scale:.1e} of max |P|; at most {rtol:g})"
        )
    if scale == 0.0 or int(torch.linalg.cholesky_ex(P)[1]) != 0:
        raise ValueError(f"{name}: not positive definite (its Cholesky factorisation fails)")


def check_taken(rls, beta: Tensor, H: Tensor, actions: Tensor, y: Tensor):
    """Validate the inputs of ``update_taken``; return ``(H, actions, y)`` as 2-D, 1-D int64, 1-D."""
    if not rls.initialized:
        raise RuntimeError(f"{type(rls).__name__}.update_taken called before initialize()")
    L = rls.num_features
    check_beta(beta, L)
    check_device(rls, beta=beta, H=H, actions=actions, y=y)
    H = as_float_matrix(H, "H", cols=L)
    k, m = H.shape[0], beta.shape[1]
    if not isinstance(actions, Tensor) or actions.shape != (k,) or actions.dtype != torch.int64:
        raise ValueError(f"actions must be an int64 tensor of shape ({k},), got {getattr(actions, 'shape', actions)}")
    if bool(((actions < 0) | (actions >= m)).any()):
        raise ValueError(f"actions must lie in [0, {m})")
    if not isinstance(y, Tensor) or not y.is_floating_point() or y.shape != (k,):
        raise ValueError(f"y must be a floating tensor of shape ({k},), got {getattr(y, 'shape', y)}")
    check_finite(y.unsqueeze(0), "y")
    return H, actions, y


def check_device(rls, **tensors: Tensor) -> None:
    """Raise ValueError naming the first tensor that is not on the device of the covariance ``P``.

    Checked first, before any value is read: a tensor on another device would otherwise fail deep in
    the update with a message that names neither.
    """
    P = getattr(rls, "P", None)
    device = (P if isinstance(P, Tensor) else rls.columns[0].P).device
    for name, tensor in tensors.items():
        if isinstance(tensor, Tensor) and tensor.device != device:
            raise ValueError(
                f"{name} is on {tensor.device} but P is on {device}: move the inputs, or the module "
                f"with .to({str(tensor.device)!r})"
            )


# --------------------------------------------------------------------------------------------
