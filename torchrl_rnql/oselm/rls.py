"""Recursive least squares on the output weights: the sequential phase of OS-ELM (paper eq. 15-16).

* :class:`RecursiveLeastSquares`: one covariance ``P`` for the whole output weight matrix (plain OS-ELM).
* :class:`PerActionRLS`: one covariance per output column (per action of a Q-network), each updated
  only by the rows whose target changes in that column.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm._checks import as_float_matrix, check_finite
from torchrl_rnql.oselm._dtype import KeepBufferDtypes
from torchrl_rnql.oselm.lsqi import rank_revealing_svd, solve_secular_equation

__all__ = ["RecursiveLeastSquares", "PerActionRLS"]


class RecursiveLeastSquares(KeepBufferDtypes, nn.Module):
    """The sequential phase of OS-ELM: recursive least squares on the output weights (eq. 15-16).

    It owns the covariance ``P`` (float64, symmetric positive definite) and updates an output weight
    matrix ``beta`` that the caller owns (an ``nn.Parameter`` of a Q-network, say), in place.

    One row ``h`` with target ``y`` (paper eq. 15-16)::

        P    <- (P - P h h^T P / (lambda_f + h^T P h)) / lambda_f
        beta <- beta + P h (y - h beta)            (with the updated P)

    A chunk of ``k`` rows ``H`` (Woodbury)::

        K    =  P H^T (lambda_f I_k + H P H^T)^-1
        P    <- (P - K H P) / lambda_f
        beta <- beta + K (Y - H beta)

    With ``lambda_f = 1`` (the default, plain OS-ELM) a chunk gives the same result as its rows one
    at a time, and after the initialisation ``P0 = (H0^T H0 + lam I)^-1`` the weights equal the batch
    ridge solution on all rows seen. ``lambda_f < 1`` is the exponential forgetting factor of RLS,
    applied once per :meth:`update` call; it lets the fit track drifting Q-learning targets.

    Plain exponential forgetting winds ``P`` up in every direction the rows do not excite (it is
    divided by ``lambda_f`` each step and nothing shrinks it back), until ``P`` overflows or loses
    positive definiteness. So forgetting is bounded: the division by ``lambda_f`` is skipped while
    ``trace(P)`` exceeds ``max_trace`` (default: ``100 trace(P0)``, a hundred times the uncertainty
    right after the initialisation).

    A single row is applied as ``P <- P - g g^T`` with ``g = P h / sqrt(lambda_f + h^T P h)``, which
    keeps ``P`` exactly symmetric; chunks are symmetrised explicitly.

    ``P`` moves with the module (``.to(device)``, ``.cuda()``) but keeps its dtype through every cast
    (``.float()``, ``.double()``, ``.to(dtype)``): the updates are computed in ``P``'s dtype whatever
    the dtype of ``beta`` and ``H``.

    Args:
        num_features: ``L``, the number of hidden nodes.

    Keyword Args:
        forgetting: the forgetting factor ``lambda_f`` in ``(0, 1]``.
        max_trace: bound on ``trace(P)`` above which forgetting pauses (``None``: ``100 trace(P0)``).
        dtype: dtype of ``P`` (float64 unless you know better).
        device: where ``P`` lives.
    """

    _keep_dtype_buffers = ("P",)

    def __init__(
        self,
        num_features: int,
        *,
        forgetting: float = 1.0,
        max_trace: Optional[float] = None,
        dtype: torch.dtype = torch.float64,
        device=None,
    ) -> None:
        super().__init__()
        if int(num_features) != num_features or num_features < 1:
            raise ValueError(f"num_features must be a positive integer, got {num_features!r}")
        forgetting = float(forgetting)
        if not (0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if max_trace is not None and not (float(max_trace) > 0 and math.isfinite(float(max_trace))):
            raise ValueError(f"max_trace must be a positive finite number or None, got {max_trace!r}")
        self.num_features = int(num_features)
        self.forgetting = forgetting
        self.max_trace = None if max_trace is None else float(max_trace)
        self._trace_cap = math.inf
        self.register_buffer("P", torch.zeros(num_features, num_features, dtype=dtype, device=device))
        # host-side scalars: kept off the device so the per-row path never synchronises on them,
        # and saved in the state_dict through get_extra_state()
        self.lam = 0.0
        self.num_updates = 0
        self._initialized = False

    @property
    def initialized(self) -> bool:
        return self._initialized

    def get_extra_state(self) -> dict:
        return {"lam": self.lam, "num_updates": self.num_updates, "initialized": self._initialized,
                "forgetting": self.forgetting, "trace_cap": self._trace_cap}

    def set_extra_state(self, state: dict) -> None:
        if float(state["forgetting"]) != self.forgetting:
            raise ValueError(
                f"checkpoint has forgetting={state['forgetting']} but this module has forgetting={self.forgetting}"
            )
        self.lam = float(state["lam"])
        self.num_updates = int(state["num_updates"])
        self._initialized = bool(state["initialized"])
        self._trace_cap = float(state.get("trace_cap", math.inf))

    # -- initialisation phase (eq. 13) ---------------------------------------------------------
    def initialize(self, H0: Tensor, T0: Tensor, *, alpha: Optional[float] = None) -> Tuple[Tensor, float]:
        """Set ``P0`` from an initial chunk and return ``(beta0, lam)`` (paper eq. 13).

        * ``alpha=None``: original OS-ELM, ``beta0 = pinv(H0) T0`` and ``P0 = (H0^T H0)^-1``;
          this needs ``H0`` of full column rank ``L`` (so ``N0 >= L``), else ``ValueError``.
        * ``alpha`` given: LSQI (:func:`lsqi`), ``P0 = (H0^T H0 + lam I)^-1``; ``lam > 0`` when the
          constraint is active, which makes ``P0`` positive definite even when ``N0 < L``. If the
          constraint is inactive and ``H0`` is rank-deficient, the directions ``H0`` never excited get
          the variance ``1/s_r^2`` of the least-determined direction it did excite.

        Nothing changes if it raises.
        """
        H0 = as_float_matrix(H0, "H0", cols=self.num_features)
        T0 = as_float_matrix(T0, "T0")
        if T0.shape[0] != H0.shape[0]:
            raise ValueError(f"H0 has {H0.shape[0]} rows but T0 has {T0.shape[0]}")
        if alpha is not None:
            alpha = float(alpha)
            if not math.isfinite(alpha) or alpha <= 0:
                raise ValueError(f"alpha must be a positive finite number, got {alpha!r}")
        U, s, Vh, b = rank_revealing_svd(H0, T0, None)
        lam = 0.0
        if alpha is not None:
            c = (s.unsqueeze(1) * b).pow(2).sum(1)
            if float((b / s.unsqueeze(1)).pow(2).sum()) > alpha * alpha:
                lam = solve_secular_equation(s, c, alpha)
        L = self.num_features
        if lam == 0.0 and s.numel() < L and alpha is None:
            raise ValueError(
                f"H0^T H0 is singular (numerical rank {s.numel()} < L = {L}); the unconstrained "
                f"initialisation needs N0 >= L linearly independent rows (got N0 = {H0.shape[0]}). "
                "Collect more initial samples, or pass an alpha small enough to make the LSQI constraint active."
            )
        beta0 = Vh.mT @ ((s / (s * s + lam)).unsqueeze(1) * b)
        # P0 = V diag(1 / (s_i^2 + lam)) V^T + (I - V V^T) / lam   (the null space of H0 gets 1/lam)
        V = Vh.mT
        P0 = (V * (1.0 / (s * s + lam))) @ Vh
        if s.numel() < L:
            # Directions H0 never excited: 1/lam when the constraint is active (exact). When it is
            # inactive (lam = 0) and H0 is rank-deficient, (H0^T H0)^-1 does not exist; give those
            # directions the variance of the least-determined seen one, 1/s_r^2, so that P0 is
            # positive definite and beta0 is still the exact LSQI (minimum-norm) solution.
            null_var = 1.0 / lam if lam > 0.0 else 1.0 / float(s[-1] ** 2)
            P0 = P0 + (torch.eye(L, dtype=P0.dtype, device=P0.device) - V @ Vh) * null_var
        P0 = 0.5 * (P0 + P0.mT)
        if not bool(torch.isfinite(P0).all()):
            raise ValueError("P0 is not finite: H0 is too ill-conditioned; pass alpha to regularise")
        with torch.no_grad():
            self.P.copy_(P0)
        self.lam = lam
        self._initialized = True
        self.num_updates = 0
        self._trace_cap = self.max_trace if self.max_trace is not None else 100.0 * float(P0.diagonal().sum())
        return beta0, lam

    # -- sequential phase (eq. 15-16) ---------------------------------------------------------------
    def update(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
        """Update ``P`` and ``beta`` in place from rows ``H (k, L)`` and targets ``Y (k, m)`` (eq. 15-16).

        ``beta`` is ``(L, m)``; it may be an ``nn.Parameter`` (the write is done under ``no_grad``).
        Every input is validated before anything is written: NaN/inf, a wrong shape, a
        non-floating dtype or a device other than ``P``'s raises ``ValueError`` and leaves ``P`` and
        ``beta`` unchanged.
        """
        if not self._initialized:
            raise RuntimeError("RecursiveLeastSquares.update called before initialize()")
        L = self.num_features
        if not isinstance(beta, Tensor) or beta.ndim != 2 or beta.shape[0] != L:
            raise ValueError(f"beta must be a tensor of shape ({L}, m), got {getattr(beta, 'shape', type(beta))}")
        _check_device(self, beta=beta, H=H, Y=Y)
        H = as_float_matrix(H, "H", cols=L)
        Y = as_float_matrix(Y, "Y", cols=beta.shape[1])
        if Y.shape[0] != H.shape[0]:
            raise ValueError(f"H has {H.shape[0]} rows but Y has {Y.shape[0]}")
        self.update_unchecked(beta, H, Y)

    def update_unchecked(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
        """:meth:`update` on inputs already validated (2-D, finite, matching shapes)."""
        lf = self.forgetting
        P = self._buffers["P"]
        if lf != 1.0 and float(P.diagonal().sum()) > self._trace_cap:
            lf = 1.0  # bounded forgetting: no wind-up past the cap (see the class docstring)
        # Work on detached views: the in-place writes reach beta's storage without autograd
        # recording them, which is what a closed-form update of an nn.Parameter needs.
        dtype = P.dtype
        H = H.detach().to(dtype)
        Y = Y.detach().to(dtype)
        b = beta.detach()
        b64 = b if b.dtype == dtype else b.to(dtype)
        if H.shape[0] == 1:
            h = H[0]
            Ph = torch.mv(P, h)
            d = lf + float(torch.dot(h, Ph))
            if not (d > 0.0 and math.isfinite(d)):
                raise ValueError(f"update is numerically unsafe (lambda_f + h^T P h = {d}); P unchanged")
            err = Y[0] - h @ b64
            g = Ph * (1.0 / math.sqrt(d))
            P.addr_(g, g, alpha=-1.0)  # g_i g_j == g_j g_i bit for bit: P stays exactly symmetric
            if lf != 1.0:
                P.div_(lf)
            b64.addr_(Ph, err, alpha=1.0 / d)  # gain P_new h = P h / (lambda_f + h^T P h)
        else:
            err = Y - H @ b64
            PHt = P @ H.mT
            S = H @ PHt
            S.diagonal().add_(lf)
            chol, info = torch.linalg.cholesky_ex(S)
            if int(info) != 0:
                raise ValueError("update is numerically unsafe (lambda_f I + H P H^T is not positive definite); P unchanged")
            K = torch.cholesky_solve(PHt.mT, chol).mT  # P H^T S^-1
            P_new = P - K @ PHt.mT
            if lf != 1.0:
                P_new.div_(lf)
            P.copy_(0.5 * (P_new + P_new.mT))
            b64.add_(K @ err)
        if b64 is not b:
            b.copy_(b64)
        self.num_updates += H.shape[0]

    def update_taken(self, beta: Tensor, H: Tensor, actions: Tensor, y: Tensor) -> None:
        """Absorb rows whose target differs from ``H beta`` only in the taken column (eq. 14-16).

        Row ``j`` gets the target ``Y[j] = h_j beta`` with ``Y[j, actions[j]] = y[j]``: the untaken
        actions have zero error. ``actions`` is ``(k,)`` int64 in ``[0, m)``, ``y`` is ``(k,)``.
        """
        H, actions, y = _check_taken(self, beta, H, actions, y)
        Y = (H.to(self.P.dtype) @ beta.detach().to(self.P.dtype)).scatter(
            -1, actions.unsqueeze(-1), y.to(self.P.dtype).unsqueeze(-1)
        )
        self.update_unchecked(beta, H, Y)

    @property
    def trace(self) -> Tensor:
        """``trace(P)`` (0-d float64 tensor)."""
        return self.P.diagonal().sum()

    def extra_repr(self) -> str:
        return f"num_features={self.num_features}, forgetting={self.forgetting}"


# --------------------------------------------------------------------------------------------


def _check_taken(rls, beta: Tensor, H: Tensor, actions: Tensor, y: Tensor):
    """Validate the inputs of ``update_taken``; return ``(H, actions, y)`` as 2-D, 1-D int64, 1-D."""
    if not rls.initialized:
        raise RuntimeError(f"{type(rls).__name__}.update_taken called before initialize()")
    L = rls.num_features
    if not isinstance(beta, Tensor) or beta.ndim != 2 or beta.shape[0] != L:
        raise ValueError(f"beta must be a tensor of shape ({L}, m), got {getattr(beta, 'shape', type(beta))}")
    _check_device(rls, beta=beta, H=H, actions=actions, y=y)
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


def _check_device(rls, **tensors: Tensor) -> None:
    """Raise ValueError naming the first tensor that is not on the device of the covariance ``P``.

    Checked first, before any value is read: a tensor on another device would otherwise fail deep in
    the update with a message that names neither.
    """
    device = (rls.P if isinstance(rls, RecursiveLeastSquares) else rls.columns[0].P).device
    for name, tensor in tensors.items():
        if isinstance(tensor, Tensor) and tensor.device != device:
            raise ValueError(
                f"{name} is on {tensor.device} but P is on {device}: move the inputs, or the module "
                f"with .to({str(tensor.device)!r})"
            )


class PerActionRLS(nn.Module):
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
        """Update column ``a`` of ``beta`` (and ``P_a``) from the rows that took action ``a`` (eq. 15-16)."""
        H, actions, y = _check_taken(self, beta, H, actions, y)
        if beta.shape[1] != self.num_actions:
            raise ValueError(f"beta must have {self.num_actions} columns, got shape {tuple(beta.shape)}")
        for a in actions.unique().tolist():
            rows = (actions == a).nonzero().squeeze(-1)
            self.columns[a].update_unchecked(beta[:, a : a + 1], H[rows], y[rows].unsqueeze(-1))

    def extra_repr(self) -> str:
        return f"num_actions={self.num_actions}, num_features={self.num_features}"
