"""Recursive least squares on the output weights: the sequential phase of OS-ELM (paper eq. 15-16).

* :class:`RecursiveLeastSquares`: one covariance ``P`` for the whole output weight matrix (plain OS-ELM),
  with regularised forgetting for ``lambda_f < 1``.
* :class:`~torchrl_rnql.oselm.per_action.PerActionRLS` (in :mod:`torchrl_rnql.oselm.per_action`): one
  covariance per output column (per action of a Q-network).
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm._atomic import AtomicLoadStateDict
from torchrl_rnql.oselm._checks import as_float_matrix, check_beta, check_device, check_spd, check_taken
from torchrl_rnql.oselm.batched_ops import chunk_terms, prior_step, rank1_terms
from torchrl_rnql.oselm._dtype import KeepBufferDtypes
from torchrl_rnql.oselm.lsqi import _ldexp, _lsqi_solve

__all__ = ["RecursiveLeastSquares"]

#: The default ``max_trace`` is this multiple of ``trace(P0)`` (docs/oselm.md, "Regularised forgetting").
DEFAULT_TRACE_GROWTH = 1e4


def _row_fitted(h: Tensor, beta: Tensor) -> Tensor:
    """``h beta`` for one row ``h (L,)`` as :class:`~torchrl_rnql.oselm.batched.BatchedRLS` computes a
    column's ``h beta``: a contiguous reduction per column, so a learner of a batch and this module
    agree bit for bit."""
    return (beta.mT.contiguous() * h).sum(-1)


def _plain(x: Tensor, dtype: torch.dtype) -> Tensor:
    """``x.detach().to(dtype)``, skipping each call that would return ``x`` itself (the per-row path)."""
    if x.requires_grad:
        x = x.detach()
    return x if x.dtype == dtype else x.to(dtype)


def _fitted(H: Tensor, beta: Tensor) -> Tensor:
    """``H beta`` for rows ``H (k, L)``: one row by :func:`_row_fitted`, a chunk by ``matmul``."""
    return H @ beta if H.shape[0] > 1 else _row_fitted(H[0], beta).unsqueeze(0)


class RecursiveLeastSquares(AtomicLoadStateDict, KeepBufferDtypes, nn.Module):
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

    **Regularised forgetting.** Plain exponential forgetting divides ``P`` by ``lambda_f`` in every
    direction, also those the rows do not excite, where nothing shrinks it back: ``P`` winds up until
    it overflows or loses positive definiteness. So forgetting decays the information ``P^-1``
    toward a prior ``N(0, I / delta)`` instead of toward zero: every ``K = prior_period`` calls
    (``K = min(L, floor(1 / (1 - lambda_f)))``) the prior's forgotten information is put back::

        P^-1 <- P^-1 + rho I,   beta <- (P^-1 + rho I)^-1 P^-1 beta,   rho = K (1 - lambda_f) delta

    computed from Cholesky factors (``P_new = C (I + rho C^T C)^-1 C^T`` with ``P = C C^T``, a Gram
    matrix: symmetric positive definite by construction), and ``P`` is symmetrised exactly. After
    ``n`` calls the prior's part of ``P^-1`` is at least ``c delta (1 - lambda_f^(n - n mod K)) I``
    with ``c = K (1 - lambda_f) lambda_f^(K-1) / (1 - lambda_f^K) >= 0.58``, so ``P`` stays
    bounded with forgetting on at every call, and ``beta`` is exactly (docs/oselm.md)::

        argmin_beta  sum_j lambda_f^(n-j) ||Y_j - H_j beta||^2 + lambda_f^n ||beta - beta0||^2_{P0^-1}
                     + rho sum_{i = 1 .. n // K} lambda_f^(n - iK) ||beta||^2

    ``delta = L / max_trace``: a direction no row ever excites settles near ``P = max_trace / L``,
    so ``trace(P)`` of a wholly unexcited ``P`` settles near ``max_trace`` (default
    ``1e4 trace(P0)``). With ``lambda_f = 1`` there is no prior term and nothing of this runs: the
    arithmetic is that of plain OS-ELM, bit for bit.

    ``P`` moves with the module (``.to(device)``, ``.cuda()``) but keeps its dtype through every cast
    (``.float()``, ``.double()``, ``.to(dtype)``): the updates are computed in ``P``'s dtype whatever
    the dtype of ``beta`` and ``H``.

    Every call that raises changes nothing: inputs are validated first, the update's safety check
    (``h^T P h >= -tol (lambda_f + |h^T P h|)``, which ``P`` positive definite guarantees) runs
    before any write, and :meth:`load_state_dict` validates ``P`` (finite, symmetric, positive
    definite, float64, ``L x L``) and restores the module if anything in the state dict fails.

    Args:
        num_features: ``L``, the number of hidden nodes.

    Keyword Args:
        forgetting: the forgetting factor ``lambda_f`` in ``(0, 1]``.
        max_trace: sets the prior precision ``delta = L / max_trace`` of regularised forgetting
            (``None``: ``1e4 trace(P0)``; docs/oselm.md says why).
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
        self.register_buffer("P", torch.zeros(num_features, num_features, dtype=dtype, device=device))
        # host-side scalars: kept off the device so the per-row path never synchronises on them,
        # and saved in the state_dict through get_extra_state()
        self.lam = 0.0
        self.num_updates = 0
        self._initialized = False
        self._prior_precision = 0.0  # delta, set by initialize()
        self._since_prior = 0  # update calls since the prior's information was last added
        # K = min(L, floor(1 / (1 - lambda_f))): the floor of P^-1 is then c delta I with c >= 0.58
        self._period = 0 if forgetting == 1.0 else min(self.num_features, max(1, int(1.0 / (1.0 - forgetting) + 1e-9)))

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def prior_precision(self) -> float:
        """``delta``: forgetting decays ``P^-1`` toward ``delta I`` (0 until :meth:`initialize`)."""
        return self._prior_precision

    @property
    def prior_period(self) -> int:
        """``K``: the prior's information is added every ``K`` update calls (0 when ``lambda_f = 1``)."""
        return self._period

    def get_extra_state(self) -> dict:
        return {"lam": self.lam, "num_updates": self.num_updates, "initialized": self._initialized,
                "forgetting": self.forgetting, "prior_precision": self._prior_precision,
                "since_prior": self._since_prior}

    def _check_extra_state(self, state, key: str = "_extra_state") -> dict:
        """``state`` as :meth:`set_extra_state` applies it; ValueError naming ``key`` if it is invalid."""
        if not isinstance(state, dict):
            raise ValueError(f"{key}: expected a dict, got {type(state).__name__}")
        missing = [k for k in ("lam", "num_updates", "initialized", "forgetting") if k not in state]
        if missing:
            raise ValueError(f"{key}: missing {missing}")
        if float(state["forgetting"]) != self.forgetting:
            raise ValueError(
                f"{key}: checkpoint has forgetting={state['forgetting']} but this module has forgetting={self.forgetting}"
            )
        lam = float(state["lam"])
        if not (lam >= 0.0 and math.isfinite(lam)):
            raise ValueError(f"{key}: lam must be a finite number >= 0, got {state['lam']!r}")
        n = state["num_updates"]
        if int(n) != n or n < 0:
            raise ValueError(f"{key}: num_updates must be an integer >= 0, got {n!r}")
        if "prior_precision" in state:
            delta = float(state["prior_precision"])
        else:  # a checkpoint of bounded forgetting (a trace cap): the cap becomes the prior's level
            cap = float(state.get("trace_cap", math.inf))
            delta = self.num_features / cap if 0.0 < cap < math.inf else 0.0
        if not (delta >= 0.0 and math.isfinite(delta)):
            raise ValueError(f"{key}: prior_precision must be a finite number >= 0, got {delta!r}")
        since = state.get("since_prior", 0)
        if int(since) != since or not (0 <= since < max(self.prior_period, 1)):
            raise ValueError(f"{key}: since_prior must be an integer in [0, {max(self.prior_period, 1)}), got {since!r}")
        return {"lam": lam, "num_updates": int(n), "initialized": bool(state["initialized"]),
                "prior_precision": delta, "since_prior": int(since)}

    def set_extra_state(self, state: dict) -> None:
        state = self._check_extra_state(state)
        self.lam = state["lam"]
        self.num_updates = state["num_updates"]
        self._initialized = state["initialized"]
        self._prior_precision = state["prior_precision"]
        self._since_prior = state["since_prior"]

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # Validate this module's entries before anything is copied; AtomicLoadStateDict restores the
        # rest of the tree if a later entry fails.
        extra_key = prefix + "_extra_state"
        initialized = self._initialized
        if extra_key in state_dict:
            initialized = self._check_extra_state(state_dict[extra_key], extra_key)["initialized"]
        key = prefix + "P"
        if key in state_dict:
            P = state_dict[key]
            L = self.num_features
            if not isinstance(P, Tensor):
                raise ValueError(f"{key}: expected a tensor, got {type(P).__name__}")
            if tuple(P.shape) != (L, L):
                raise ValueError(f"{key}: expected shape ({L}, {L}), got {tuple(P.shape)}")
            if P.dtype != self.P.dtype:
                raise ValueError(f"{key}: expected dtype {self.P.dtype} (P keeps its dtype), got {P.dtype}")
            if initialized:
                check_spd(P.detach(), key)
            elif not bool(torch.isfinite(P).all()):
                raise ValueError(f"{key}: contains NaN or inf")
        super()._load_from_state_dict(state_dict, prefix, *args)

    def _snapshot(self) -> tuple:
        return self.P.clone(), self.get_extra_state()

    def _restore(self, saved: tuple) -> None:
        with torch.no_grad():
            self.P.copy_(saved[0])
        self.set_extra_state(saved[1])

    # -- initialisation phase (eq. 13) ---------------------------------------------------------
    def initialize(self, H0: Tensor, T0: Tensor, *, alpha: Optional[float] = None) -> Tuple[Tensor, float]:
        """Set ``P0`` from an initial chunk and return ``(beta0, lam)`` (paper eq. 13).

        * ``alpha=None``: original OS-ELM, ``P0 = pinv(H0^T H0)`` and ``beta0 = P0 H0^T T0`` (the
          minimum-norm least-squares solution ``pinv(H0) T0``, with the Gram matrix's rank cut-off
          ``s_i > sqrt(L eps) s_1``): ``(H0^T H0)^-1`` where ``H0`` has full rank ``L``. Where it has
          not (``N0 < L``, repeated rows), the never-excited directions get the variance ``1/s_r^2``
          of the least-determined excited one (docs/oselm.md says why).
        * ``alpha`` given: LSQI (:func:`lsqi`), ``P0 = (H0^T H0 + lam I)^-1``; ``lam > 0`` when the
          constraint is active, which makes ``P0`` positive definite even when ``N0 < L``. If the
          constraint is inactive and ``H0`` is rank-deficient, the never-excited directions get
          ``1/s_r^2`` as above.

        With ``lam = 0`` and rank ``r < L`` the sequential phase is then exact recursive least squares
        with a prior of precision ``s_r^2`` on the never-excited subspace only:
        ``beta = (G + s_r^2 (I - V V^T))^-1 sum h^T y`` with ``G`` the Gram matrix of every row seen.

        ``H0`` and ``T0`` are rescaled internally (as in :func:`lsqi`); a ``P0`` that is not finite
        and positive definite in float64 (``H0`` of scale 1e-200, say) raises ``ValueError``.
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
        L = self.num_features
        # The original start is P0 = pinv(H0^T H0), beta0 = P0 H0^T T0 (spec: "use pinv"). The pinv of
        # the L x L Gram matrix keeps the eigenvalues s_i^2 > L eps s_1^2, that is s_i > sqrt(L eps) s_1:
        # smaller ones are below float64's resolution of H0^T H0 and count as never excited
        # (docs/oselm.md, "The original start when N0 < L").
        rcond = math.sqrt(L * torch.finfo(torch.float64).eps) if alpha is None else None
        sol = _lsqi_solve(H0, T0, alpha, rcond)
        s_hat, lam_hat, lam = sol.s_hat, sol.lam_hat, sol.lam
        r = s_hat.numel()
        beta0 = sol.beta
        # P0 = V diag(1 / (s_i^2 + lam)) V^T + (I - V V^T) / lam   (the null space of H0 gets 1/lam),
        # assembled in the scaled units (s = s_hat 2^e, lam = lam_hat 4^e) and scaled back by 4^-e.
        Vh = sol.Vh
        V = Vh.mT
        P0 = (V * (1.0 / (s_hat * s_hat + lam_hat))) @ Vh
        if r < L:
            # Directions H0 never excited: 1/lam when the constraint is active (exact). When it is
            # inactive or absent (lam = 0: the original start, or LSQI with ||pinv(H0) T0|| <= alpha)
            # and H0 is rank-deficient, (H0^T H0)^-1 does not exist; give those directions the
            # variance of the least-determined seen one, 1/s_r^2, so that P0 is positive definite
            # and beta0 is still the exact minimum-norm solution pinv(H0) T0.
            null_var = 1.0 / lam_hat if lam_hat > 0.0 else 1.0 / float(s_hat[-1] ** 2)
            P0 = P0 + (torch.eye(L, dtype=P0.dtype, device=P0.device) - V @ Vh) * null_var
        P0 = _ldexp(P0, -2 * sol.e)
        P0 = 0.5 * (P0 + P0.mT)
        if not bool(torch.isfinite(P0).all()):
            raise ValueError("P0 is not finite: H0 is too ill-conditioned or too small in scale; pass alpha to regularise")
        if int(torch.linalg.cholesky_ex(P0)[1]) != 0:
            raise ValueError("P0 is not positive definite in float64: H0 is too large in scale (P0 underflows)")
        trace0 = float(P0.diagonal().sum())
        max_trace = self.max_trace if self.max_trace is not None else DEFAULT_TRACE_GROWTH * trace0
        delta = L / max_trace
        if not math.isfinite(delta):
            raise ValueError(f"the prior precision L / max_trace = {delta} is not finite (trace(P0) = {trace0:.3e})")
        with torch.no_grad():
            self.P.copy_(P0)
        self.lam = lam
        self._initialized = True
        self.num_updates = 0
        self._prior_precision = delta
        self._since_prior = 0
        return beta0, lam

    # -- sequential phase (eq. 15-16) ---------------------------------------------------------------
    def update(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
        """Update ``P`` and ``beta`` in place from rows ``H (k, L)`` and targets ``Y (k, m)`` (eq. 15-16).

        ``beta`` is ``(L, m)`` floating; it may be an ``nn.Parameter`` (the write is done under
        ``no_grad``). Every input is validated before anything is written: NaN/inf, a wrong shape, a
        non-floating dtype (``beta`` included: an integer ``beta`` would truncate the update), a
        device other than ``P``'s or a numerically unsafe update raises ``ValueError`` and leaves
        ``P`` and ``beta`` unchanged.
        """
        if not self._initialized:
            raise RuntimeError("RecursiveLeastSquares.update called before initialize()")
        L = self.num_features
        check_beta(beta, L)
        check_device(self, beta=beta, H=H, Y=Y)
        H = as_float_matrix(H, "H", cols=L)
        Y = as_float_matrix(Y, "Y", cols=beta.shape[1])
        if Y.shape[0] != H.shape[0]:
            raise ValueError(f"H has {H.shape[0]} rows but Y has {Y.shape[0]}")
        self.update_unchecked(beta, H, Y)

    def update_unchecked(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
        """:meth:`update` on inputs already validated (2-D, finite, matching shapes, floating ``beta``)."""
        period = self._period
        if period == 0 or self._since_prior + 1 < period:
            self._absorb(beta, H, Y)
            if period:
                self._since_prior += 1
        else:
            # the call that adds the prior's information: all of it, or (if the Cholesky of the
            # top-up fails) none of it
            P = self._buffers["P"]
            b = beta.detach()
            saved = P.clone(), b.clone()
            self._absorb(beta, H, Y)
            try:
                self._add_prior(b)
            except ValueError:
                with torch.no_grad():
                    P.copy_(saved[0])
                    b.copy_(saved[1])
                raise
            self._since_prior = 0
        self.num_updates += H.shape[0]

    def _absorb(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
        """The rows' update (eq. 15-16) with forgetting ``P <- P / lambda_f``; writes only after its checks.

        The arithmetic is that of :class:`~torchrl_rnql.oselm.batched.BatchedRLS` at ``N = 1``
        (:func:`~torchrl_rnql.oselm.batched_ops.rank1_terms` for one row,
        :func:`~torchrl_rnql.oselm.batched_ops.chunk_terms` for a chunk): a learner of a batch and this
        module compute the same bits from the same rows.
        """
        lf = self.forgetting
        P = self._buffers["P"]
        # Work on detached views: the in-place writes reach beta's storage without autograd
        # recording them, which is what a closed-form update of an nn.Parameter needs.
        dtype = P.dtype
        H = _plain(H, dtype)
        Y = _plain(Y, dtype)
        b = beta.detach() if beta.requires_grad else beta
        b64 = b if b.dtype == dtype else b.to(dtype)
        if H.shape[0] == 1:
            h = H[0]
            Ph, d, outer = rank1_terms(P, h, lf)
            err = Y[0] - _row_fitted(h, b64)
            P.sub_(outer)
            if lf != 1.0:
                P.div_(lf)
            b64.add_(Ph.unsqueeze(-1) * (err / d))  # gain P_new h = P h / (lambda_f + h^T P h)
        else:
            err = Y - _fitted(H, b64)
            K, P_new = chunk_terms(P.unsqueeze(0), H.unsqueeze(0), lf)
            P.copy_(P_new[0])
            b64.add_(K[0] @ err)
        if b64 is not b:
            b.copy_(b64)

    def _add_prior(self, b: Tensor) -> None:
        """Regularised forgetting: ``P^-1 <- P^-1 + rho I`` and ``beta <- beta - rho P_new beta``
        (:func:`~torchrl_rnql.oselm.batched_ops.prior_step` at ``N = 1``)."""
        P = self._buffers["P"]
        rho = self._period * (1.0 - self.forgetting) * self._prior_precision
        b64 = b if b.dtype == P.dtype else b.to(P.dtype)
        P_new, b_new = prior_step(P.unsqueeze(0), b64.unsqueeze(0), torch.tensor([rho], dtype=P.dtype, device=P.device))
        P.copy_(P_new[0])
        b.copy_(b_new[0])

    def update_taken(self, beta: Tensor, H: Tensor, actions: Tensor, y: Tensor) -> None:
        """Absorb rows whose target differs from ``H beta`` only in the taken column (eq. 14-16).

        Row ``j`` gets the target ``Y[j] = h_j beta`` with ``Y[j, actions[j]] = y[j]``: the untaken
        actions have zero error. ``actions`` is ``(k,)`` int64 in ``[0, m)``, ``y`` is ``(k,)``.
        """
        H, actions, y = check_taken(self, beta, H, actions, y)
        # h beta as _absorb computes it, so the untaken columns' errors are exactly 0
        dtype = self.P.dtype
        Y = _fitted(H.to(dtype), beta.detach().to(dtype)).scatter(
            -1, actions.unsqueeze(-1), y.to(dtype).unsqueeze(-1)
        )
        self.update_unchecked(beta, H, Y)

    @property
    def trace(self) -> Tensor:
        """``trace(P)`` (0-d float64 tensor)."""
        return self.P.diagonal().sum()

    def extra_repr(self) -> str:
        return f"num_features={self.num_features}, forgetting={self.forgetting}"


def __getattr__(name: str):
    # PerActionRLS lived in this module before it moved to torchrl_rnql.oselm.per_action
    if name == "PerActionRLS":
        from torchrl_rnql.oselm.per_action import PerActionRLS

        return PerActionRLS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------------------------
