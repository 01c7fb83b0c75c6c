"""N independent OS-ELM learners in one set of tensors: a learner dimension (torch only).

* :class:`BatchedRandomHiddenLayer`: ``N`` random hidden layers (eq. 10-11); layer ``i`` is
  bit-identical to ``RandomHiddenLayer(..., seed=seeds[i])``.
* :class:`BatchedRLS` (defined in :mod:`torchrl_rnql.oselm.batched_rls`, importable from here): ``N``
  recursive least squares (eq. 15-16), one covariance per learner (``"shared"``) or per learner and
  action (``"per_action"``), started per learner by the LSQI (eq. 13) of
  :meth:`RecursiveLeastSquares.initialize`.

Learner ``i`` of a batch computes what it would compute alone (``N = 1``), bit for bit: every
matrix-vector product is an elementwise product and a reduction over the last dimension, whose
result for one row does not depend on how many rows there are (``bmm`` takes another kernel for a
batch of one), and :func:`per_learner` keeps elementwise kernels from depending on ``N``. The numerics are those of the one-row path of :meth:`RecursiveLeastSquares.update_unchecked`
(``P <- P - g g^T`` with ``g = P h / sqrt(d)``, ``beta += P h err / d``, ``d = 1 + h^T P h``),
with regularised forgetting for ``forgetting < 1`` (``d = lambda_f + h^T P h``, ``P <- (P - g g^T) /
lambda_f`` and, every ``K``-th update call of each covariance, the prior's information: the
:meth:`RecursiveLeastSquares._add_prior` step, batched over the covariances it is due for).
See docs/batched.md.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm.batched_ops import COVARIANCES, batched_matvec, per_learner  # noqa: F401 (re-exported)
from torchrl_rnql.oselm.batched_rls import BatchedRLS  # noqa: F401 (re-exported: its home since it grew)
from torchrl_rnql.oselm.hidden import ACTIVATIONS, RandomHiddenLayer

__all__ = ["BatchedRLS", "BatchedRandomHiddenLayer", "batched_hidden_features", "batched_matvec",
           "batched_q_values", "per_learner"]

def batched_hidden_features(x: Tensor, weight: Tensor, bias: Tensor, activation: str) -> Tensor:
    """``h(x)`` of eq. 10-11 per learner: ``x (N, in)`` or ``(N, B, in)`` -> ``(N, L)`` or ``(N, B, L)``.

    ``weight`` is ``(N, L, in)`` and ``bias`` ``(N, L)``; computed in the weights' dtype.
    """
    x = x.to(weight.dtype)
    if x.ndim == 3:
        weight, bias = weight.unsqueeze(1), bias.unsqueeze(1)
    if activation == "rbf":
        sq_dist = (x.unsqueeze(-2) - weight).pow(2).sum(-1)
        return per_learner(torch.exp, -bias * sq_dist)
    z = batched_matvec(weight, x) + bias
    return per_learner(torch.sigmoid if activation == "sigmoid" else torch.tanh, z)


def batched_q_values(H: Tensor, beta: Tensor) -> Tensor:
    """``h beta`` per learner: ``H (N, [B,] L)`` and ``beta (N, L, A)`` -> ``(N, [B,] A)`` (eq. 12)."""
    if H.ndim == 3:
        beta = beta.unsqueeze(1)
    return (H.unsqueeze(-1) * beta).sum(-2)


class BatchedRandomHiddenLayer(nn.Module):
    """``N`` random hidden layers ``h_i(s)`` (eq. 10-11), one per seed, stacked.

    Layer ``i`` is drawn exactly as ``RandomHiddenLayer(in_features, num_hidden, seed=seeds[i],
    activation=activation, scale=scale)`` draws it (its own CPU generator, float64), so its weights
    are bit-identical to that layer's; they are stacked into ``weight (N, L, in)`` and ``bias (N, L)``.

    Args:
        in_features: size of the input ``s``.
        num_hidden: number of hidden nodes ``L``.
        seeds: one seed per learner (``N = len(seeds)``).

    Keyword Args:
        activation: ``"sigmoid"``, ``"tanh"`` or ``"rbf"``.
        scale: spread of the draw (as for :class:`RandomHiddenLayer`).
        trainable: parameters instead of buffers (BPQL trains them).
        dtype: the dtype the layers compute in.
        device: where the weights live.

    Examples:
        >>> import torch
        >>> from torchrl_rnql.oselm import RandomHiddenLayer
        >>> from torchrl_rnql.oselm.batched import BatchedRandomHiddenLayer
        >>> layers = BatchedRandomHiddenLayer(5, 8, seeds=[3, 4])
        >>> bool((layers.weight[1] == RandomHiddenLayer(5, 8, seed=4).weight).all())
        True
        >>> layers(torch.zeros(2, 5)).shape, layers(torch.zeros(2, 7, 5)).shape
        (torch.Size([2, 8]), torch.Size([2, 7, 8]))
    """

    def __init__(
        self,
        in_features: int,
        num_hidden: int,
        seeds: Sequence[int],
        *,
        activation: str = "sigmoid",
        scale: float = 1.0,
        trainable: bool = False,
        dtype: torch.dtype = torch.float64,
        device=None,
    ) -> None:
        super().__init__()
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("seeds must name at least one learner")
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        # RandomHiddenLayer validates the rest and draws each layer with its own generator
        layers = [RandomHiddenLayer(in_features, num_hidden, activation=activation, seed=s, scale=scale)
                  for s in seeds]
        self.in_features, self.num_hidden = int(in_features), int(num_hidden)
        self.num_learners, self.seeds = len(seeds), seeds
        self.activation, self.scale = activation, float(scale)
        weight = torch.stack([layer.weight for layer in layers]).to(device=device, dtype=dtype)
        bias = torch.stack([layer.bias for layer in layers]).to(device=device, dtype=dtype)
        if trainable:
            self.weight, self.bias = nn.Parameter(weight), nn.Parameter(bias)
        else:
            self.register_buffer("weight", weight)
            self.register_buffer("bias", bias)

    def forward(self, x: Tensor) -> Tensor:
        """``h(x)``: ``(N, in) -> (N, L)`` or ``(N, B, in) -> (N, B, L)``, in the layers' dtype."""
        if x.ndim not in (2, 3) or x.shape[0] != self.num_learners or x.shape[-1] != self.in_features:
            raise ValueError(f"x must be ({self.num_learners}, [B,] {self.in_features}), got {tuple(x.shape)}")
        return batched_hidden_features(x, self.weight, self.bias, self.activation)

    def extra_repr(self) -> str:
        return (f"num_learners={self.num_learners}, in_features={self.in_features}, "
                f"num_hidden={self.num_hidden}, activation={self.activation!r}")
