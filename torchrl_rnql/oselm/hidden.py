"""The random hidden layer ``h(s)`` of a single-hidden-layer network (paper eq. 10-11)."""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm._atomic import AtomicLoadStateDict
from torchrl_rnql.oselm._checks import check_state_tensor

__all__ = ["ACTIVATIONS", "RandomHiddenLayer", "hidden_features"]

ACTIVATIONS = ("sigmoid", "tanh", "rbf")


def hidden_features(x: Tensor, weight: Tensor, bias: Tensor, activation: str) -> Tensor:
    """``h(x)`` of eq. 10-11 for given weights, shape ``(..., L)``, in the weights' dtype.

    :meth:`RandomHiddenLayer.forward` is this function on the layer's own weights; a caller that
    holds the weights elsewhere (a TorchRL loss's parameter copy) calls it directly.
    """
    x = x.to(weight.dtype)
    if activation == "rbf":
        sq_dist = (x.unsqueeze(-2) - weight).pow(2).sum(-1)
        return torch.exp(-bias * sq_dist)
    z = torch.nn.functional.linear(x, weight, bias)
    return torch.sigmoid(z) if activation == "sigmoid" else torch.tanh(z)


class RandomHiddenLayer(AtomicLoadStateDict, nn.Module):
    """The hidden layer ``h(s)`` of a single-hidden-layer network (paper eq. 10-11).

    * additive nodes: ``h_i(s) = g(a_i . s + b_i)`` with ``g`` the sigmoid or tanh and
      ``a_i, b_i ~ U[-1, 1]``;
    * RBF nodes: ``h_i(s) = exp(-b_i ||s - a_i||^2)`` with centres ``a_i ~ U[-1, 1]`` and
      widths ``b_i ~ U[0, 1]``.

    The weights are drawn from ``seed`` on the CPU in float64 and then cast, so the same seed gives
    the same layer on every device. They are buffers (fixed, as ELM requires) unless
    ``trainable=True``, which makes them parameters (the BPQL baseline trains them).
    :meth:`reset_parameters` draws them again. They follow ``.to(device)`` and dtype casts
    (``.float()``, ``.double()``) like any buffer or parameter.

    Args:
        in_features: size of the input ``s``.
        num_hidden: number of hidden nodes ``L``.

    Keyword Args:
        activation: ``"sigmoid"``, ``"tanh"`` or ``"rbf"``.
        seed: seed of the generator that draws the weights; ``None`` draws from torch's global RNG.
        trainable: register the weights as ``nn.Parameter`` instead of buffers.
        scale: spread of the random draw: additive nodes take ``a_i, b_i ~ U[-scale, scale]``, RBF
            widths ``b_i ~ U[0, scale^2]`` (centres stay in ``U[-1, 1]``). Inputs in ``[0, 1]`` and
            ``scale = 1`` give nearly linear, strongly collinear sigmoid features; a larger scale
            makes them sharper and less collinear.
        dtype: the dtype the layer computes in (inputs are cast to it).
        device: where the weights live.
    """

    def __init__(
        self,
        in_features: int,
        num_hidden: int,
        *,
        activation: str = "sigmoid",
        seed: Optional[int] = None,
        trainable: bool = False,
        scale: float = 1.0,
        dtype: torch.dtype = torch.float64,
        device=None,
    ) -> None:
        super().__init__()
        scale = float(scale)
        if not (scale > 0 and math.isfinite(scale)):
            raise ValueError(f"scale must be a positive finite number, got {scale!r}")
        if int(in_features) != in_features or in_features < 1:
            raise ValueError(f"in_features must be a positive integer, got {in_features!r}")
        if int(num_hidden) != num_hidden or num_hidden < 1:
            raise ValueError(f"num_hidden must be a positive integer, got {num_hidden!r}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        self.in_features = int(in_features)
        self.num_hidden = int(num_hidden)
        self.activation = activation
        self.seed = None if seed is None else int(seed)
        self.scale = scale
        weight, bias = self._draw()
        weight = weight.to(device=device, dtype=dtype)
        bias = bias.to(device=device, dtype=dtype)
        if trainable:
            self.weight = nn.Parameter(weight)
            self.bias = nn.Parameter(bias)
        else:
            self.register_buffer("weight", weight)
            self.register_buffer("bias", bias)

    def _draw(self) -> Tuple[Tensor, Tensor]:
        """A fresh ``(weight, bias)`` on the CPU in float64 (eq. 10-11), from ``seed`` when it is set."""
        gen = torch.Generator(device="cpu")
        if self.seed is None:
            gen.manual_seed(int(torch.randint(0, 2**62, (1,)).item()))
        else:
            gen.manual_seed(self.seed)
        L, d, scale = self.num_hidden, self.in_features, self.scale
        weight = torch.rand(L, d, generator=gen, dtype=torch.float64) * 2 - 1
        if self.activation == "rbf":
            bias = torch.rand(L, generator=gen, dtype=torch.float64)
            bias = bias * scale * scale  # widths: ||s - a||^2 scales as 1/scale^2 for a fixed sharpness
        else:
            weight = weight * scale
            bias = (torch.rand(L, generator=gen, dtype=torch.float64) * 2 - 1) * scale
        return weight, bias

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # a checkpoint's weights must be what the layer computes with: floating, finite, same shape
        for name in ("weight", "bias"):
            check_state_tensor(state_dict, prefix + name, getattr(self, name).shape)
        super()._load_from_state_dict(state_dict, prefix, *args)

    def reset_parameters(self) -> None:
        """Draw the weights again (eq. 10-11): the same ones for a set ``seed``, fresh ones for ``None``.

        The draw is written in place, so the weights keep their dtype, device and identity (a TorchRL
        loss that holds them, and an optimizer of trainable weights, see the new values).
        """
        weight, bias = self._draw()
        with torch.no_grad():
            self.weight.copy_(weight)
            self.bias.copy_(bias)

    def forward(self, x: Tensor) -> Tensor:
        """``H = h(x)`` of shape ``(..., num_hidden)``, computed in the layer's dtype."""
        return hidden_features(x, self.weight, self.bias, self.activation)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, num_hidden={self.num_hidden}, activation={self.activation!r}"


# --------------------------------------------------------------------------------------------
