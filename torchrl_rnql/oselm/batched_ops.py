"""The products of the batched learners whose result for learner ``n`` does not depend on ``N``.

Shared by :mod:`torchrl_rnql.oselm.batched` (hidden layers, Q-values) and
:mod:`torchrl_rnql.oselm.batched_rls` (the covariance updates).
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["COVARIANCES", "batched_matvec", "per_learner", "positive_int"]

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
