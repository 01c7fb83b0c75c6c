"""The OS-ELM regressor ``y = h(x) beta``: a random hidden layer fitted by LSQI and RLS."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm._atomic import AtomicLoadStateDict
from torchrl_rnql.oselm._checks import as_float_matrix, check_state_tensor
from torchrl_rnql.oselm.hidden import RandomHiddenLayer, hidden_features
from torchrl_rnql.oselm.rls import RecursiveLeastSquares

__all__ = ["OSELM"]


class OSELM(AtomicLoadStateDict, nn.Module):
    """Online sequential extreme learning machine: a regressor ``y = h(x) beta`` (paper eq. 10-16).

    The hidden layer is random and fixed (:class:`RandomHiddenLayer`); ``beta`` is fitted in closed
    form, first on an initial chunk (:meth:`initialize`, eq. 13), then row by row or chunk by chunk
    (:meth:`partial_fit`, eq. 15-16). :meth:`state_dict` holds the hidden weights, ``beta`` and ``P``,
    so a loaded model continues exactly. :meth:`load_state_dict` validates every entry (``beta``
    floating, finite and ``(L, m)``; ``P`` symmetric positive definite) and leaves the model as it
    was if any entry fails.

    Args:
        in_features: input size.
        out_features: output size ``m``.
        num_hidden: number of hidden nodes ``L``.

    Keyword Args:
        activation: ``"sigmoid"``, ``"tanh"`` or ``"rbf"``.
        seed: seed of the hidden weights.
        dtype: the dtype of the hidden layer and of ``beta`` (``P`` is float64 always).
        device: where everything lives.
        forgetting: RLS forgetting factor in ``(0, 1]`` (1 = plain OS-ELM).

    Examples:
        >>> import torch
        >>> from torchrl_rnql import OSELM
        >>> g = torch.Generator().manual_seed(0)
        >>> x = torch.rand(1000, 1, generator=g, dtype=torch.float64) * 6 - 3
        >>> y = torch.sin(x)
        >>> model = OSELM(1, 1, 40, activation="rbf", seed=0)
        >>> lam = model.initialize(x[:20], y[:20], alpha=5.0)  # 20 rows < 40 nodes: LSQI starts anyway
        >>> for i in range(20, 1000):
        ...     _ = model.partial_fit(x[i], y[i])
        >>> grid = torch.linspace(-3, 3, 100, dtype=torch.float64).unsqueeze(1)
        >>> bool((model.predict(grid) - torch.sin(grid)).abs().max() < 0.05)
        True
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        num_hidden: int,
        *,
        activation: str = "sigmoid",
        seed: Optional[int] = None,
        dtype: torch.dtype = torch.float64,
        device=None,
        forgetting: float = 1.0,
    ) -> None:
        super().__init__()
        if int(out_features) != out_features or out_features < 1:
            raise ValueError(f"out_features must be a positive integer, got {out_features!r}")
        self.in_features = int(in_features)
        self.out_features = int(out_features)
        self.hidden_layer = RandomHiddenLayer(
            in_features, num_hidden, activation=activation, seed=seed, dtype=dtype, device=device
        )
        self.rls = RecursiveLeastSquares(num_hidden, forgetting=forgetting, device=device)
        self.register_buffer("beta", torch.zeros(num_hidden, out_features, dtype=dtype, device=device))

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # beta floating (an integer beta would truncate every update), finite, (L, m); P: RecursiveLeastSquares
        check_state_tensor(state_dict, prefix + "beta", self.beta.shape)
        super()._load_from_state_dict(state_dict, prefix, *args)

    @property
    def P(self) -> Tensor:
        """The float64 covariance ``P`` (L x L)."""
        return self.rls.P

    @property
    def initialized(self) -> bool:
        return self.rls.initialized

    def hidden(self, X: Tensor) -> Tensor:
        """``H = h(X)``, shape ``(N, L)``."""
        X = as_float_matrix(X, "X", cols=self.in_features)
        return self.hidden_layer(X)

    def initialize(self, X0: Tensor, T0: Tensor, *, alpha: Optional[float] = None) -> float:
        """Fit the initial chunk and return the LSQI multiplier ``lam`` (paper eq. 13).

        ``alpha=None`` is the original OS-ELM start (``P0 = (H0^T H0)^-1``; pinv where ``H0`` has rank < L);
        with ``alpha`` the start is LSQI with ``P0 = (H0^T H0 + lam I)^-1``.
        """
        H0 = self.hidden(X0)
        T0 = as_float_matrix(T0, "T0", cols=self.out_features)
        beta0, lam = self.rls.initialize(H0, T0, alpha=alpha)
        with torch.no_grad():
            self.beta.copy_(beta0)
        return lam

    def partial_fit(self, X: Tensor, T: Tensor) -> "OSELM":
        """Learn one row (1-D ``X``) or a chunk (2-D) by recursive least squares (eq. 15-16)."""
        layer = self.hidden_layer  # its forward without the module call: the per-row path is short
        X = as_float_matrix(X, "X", cols=self.in_features)
        H = hidden_features(X, layer.weight, layer.bias, layer.activation)  # finite: every activation is bounded
        T = as_float_matrix(T, "T", cols=self.out_features)
        if T.shape[0] != H.shape[0]:
            raise ValueError(f"X has {H.shape[0]} rows but T has {T.shape[0]}")
        rls = self.rls
        if not rls.initialized:
            raise RuntimeError("OSELM.partial_fit called before initialize()")
        rls.update_unchecked(self._buffers["beta"], H, T)
        return self

    def predict(self, X: Tensor) -> Tensor:
        """``h(X) beta``, shape ``(N, m)``."""
        return self.hidden(X) @ self.beta

    def forward(self, X: Tensor) -> Tensor:
        return self.predict(X)
