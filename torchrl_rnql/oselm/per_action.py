"""One recursive least squares per output column: a covariance per action (paper eq. 15-16)."""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm._atomic import AtomicLoadStateDict
from torchrl_rnql.oselm._checks import check_taken
from torchrl_rnql.oselm.rls import RecursiveLeastSquares

__all__ = ["PerActionRLS"]


class PerActionRLS(AtomicLoadStateDict, nn.Module):
    """One recursive least squares per output column: a covariance per action (eq. 15-16).

    With a single ``P`` for a Q-network's whole ``beta``, every sample shrinks ``P`` for every
    action, so an action's column learns at the rate of the total sample count, not its own. Here
    column ``a`` has its own ``P_a`` (L x L, float64), updated only by the rows that took action
    ``a``. All start from the same ``P0`` (:meth:`initialize`), so right after the start this equals
    the shared covariance. See docs/oselm.md.

    Args:
        num_actions: the number of output columns ``m``.
        num_features: ``L``, the number of hidden nodes.

    Keyword Args:
        forgetting, max_trace, dtype, device: as for :class:`RecursiveLeastSquares`, per action.

    Each ``P_a`` moves with ``.to(device)`` and keeps its dtype through casts, as in
    :class:`RecursiveLeastSquares`.

    Examples:
        >>> import torch
        >>> from torchrl_rnql.oselm import PerActionRLS
        >>> rls = PerActionRLS(2, 3)
        >>> H0, T0 = torch.rand(10, 3, dtype=torch.float64), torch.rand(10, 2, dtype=torch.float64)
        >>> beta, lam = rls.initialize(H0, T0, alpha=0.5)
        >>> rls.update_taken(beta, torch.rand(4, 3, dtype=torch.float64), torch.tensor([0, 0, 1, 0]),
        ...                  torch.rand(4, dtype=torch.float64))
        >>> [r.num_updates for r in rls.columns]
        [3, 1]
    """

    def __init__(
        self,
        num_actions: int,
        num_features: int,
        *,
        forgetting: float = 1.0,
        max_trace: Optional[float] = None,
        dtype: torch.dtype = torch.float64,
        device=None,
    ) -> None:
        super().__init__()
        if int(num_actions) != num_actions or num_actions < 1:
            raise ValueError(f"num_actions must be a positive integer, got {num_actions!r}")
        self.num_actions = int(num_actions)
        self.num_features = int(num_features)
        self.columns = nn.ModuleList(
            RecursiveLeastSquares(num_features, forgetting=forgetting, max_trace=max_trace, dtype=dtype, device=device)
            for _ in range(self.num_actions)
        )

    @property
    def initialized(self) -> bool:
        return self.columns[0].initialized

    @property
    def lam(self) -> float:
        """The Lagrange multiplier of the LSQI start (shared by every column)."""
        return self.columns[0].lam

    @property
    def num_updates(self) -> int:
        """Rows absorbed, all columns together."""
        return sum(rls.num_updates for rls in self.columns)

    @property
    def trace(self) -> Tensor:
        """The mean of the columns' ``trace(P_a)``: it starts at ``trace(P0)`` as the shared one does."""
        return torch.stack([rls.P.diagonal().sum() for rls in self.columns]).mean()

    def initialize(self, H0: Tensor, T0: Tensor, *, alpha: Optional[float] = None) -> Tuple[Tensor, float]:
        """Every column starts from the joint ``P0`` and ``beta0`` of :meth:`RecursiveLeastSquares.initialize`."""
        first = self.columns[0]
        beta0, lam = first.initialize(H0, T0, alpha=alpha)
        state = first.state_dict()
        for rls in self.columns[1:]:
            rls.load_state_dict(state)
        return beta0, lam

    def update_taken(self, beta: Tensor, H: Tensor, actions: Tensor, y: Tensor) -> None:
        """Update column ``a`` of ``beta`` (and ``P_a``) from the rows that took action ``a`` (eq. 15-16).

        Rows of several actions are applied whole or not at all: if one column's update raises, every
        column and ``beta`` are restored.
        """
        H, actions, y = check_taken(self, beta, H, actions, y)
        if beta.shape[1] != self.num_actions:
            raise ValueError(f"beta must have {self.num_actions} columns, got shape {tuple(beta.shape)}")
        taken = actions.unique().tolist()
        if len(taken) == 1:  # one column: its update is all-or-nothing by itself
            a = taken[0]
            self.columns[a].update_unchecked(beta[:, a : a + 1], H, y.unsqueeze(-1))
            return
        # several columns: applied whole or not at all
        saved = [(self.columns[a], self.columns[a]._snapshot()) for a in taken]
        saved_beta = beta.detach().clone()
        try:
            for a in taken:
                rows = (actions == a).nonzero().squeeze(-1)
                self.columns[a].update_unchecked(beta[:, a : a + 1], H[rows], y[rows].unsqueeze(-1))
        except BaseException:
            for rls, state in saved:
                rls._restore(state)
            with torch.no_grad():
                beta.detach().copy_(saved_beta)
            raise

    def extra_repr(self) -> str:
        return f"num_actions={self.num_actions}, num_features={self.num_features}"


# --------------------------------------------------------------------------------------------
