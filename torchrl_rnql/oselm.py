"""The math core: random hidden layers, LSQI, and recursive least squares (OS-ELM).

Torch only; nothing here knows about TorchRL or robots.

The equation numbers are those of Yang, Shi & Rong (2016), "Random neural Q-learning for
obstacle avoidance of a mobile robot in unknown environments"; the section numbers (§) are those
of the reconstructed spec (``shared/paper/rnql-spec.md``):

* eq. 10-11 (spec §1): the single-hidden-layer network ``Q(s) = h(s) beta``
  -> :class:`RandomHiddenLayer`;
* eq. 13 and 21-31 (spec §2): the initial output weights by least squares under the quadratic
  inequality constraint ``||beta||_F <= alpha`` (LSQI), solved by SVD and the secular equation
  -> :func:`lsqi`, :func:`secular_equation`;
* eq. 15-16 (spec §3): the sequential phase, recursive least squares one row at a time or a chunk
  at a time (Woodbury) -> :class:`RecursiveLeastSquares`;
* :class:`OSELM` composes the two into a plain online regressor.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor, nn

__all__ = [
    "ACTIVATIONS",
    "OSELM",
    "RandomHiddenLayer",
    "RecursiveLeastSquares",
    "lsqi",
    "secular_equation",
    "solve_secular_equation",
]

ACTIVATIONS = ("sigmoid", "tanh", "rbf")


# --------------------------------------------------------------------------------------------
# validation shared by every entry point
# --------------------------------------------------------------------------------------------
def _as_float_matrix(x, name: str, *, cols: Optional[int] = None) -> Tensor:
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
    _check_finite(x, name)
    return x


def _check_finite(x: Tensor, name: str) -> None:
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
# eq. 10-11: the random hidden layer
# --------------------------------------------------------------------------------------------
class RandomHiddenLayer(nn.Module):
    """The hidden layer ``h(s)`` of a single-hidden-layer network (paper eq. 10-11, spec §1).

    * additive nodes: ``h_i(s) = g(a_i . s + b_i)`` with ``g`` the sigmoid or tanh and
      ``a_i, b_i ~ U[-1, 1]``;
    * RBF nodes: ``h_i(s) = exp(-b_i ||s - a_i||^2)`` with centres ``a_i ~ U[-1, 1]`` and
      widths ``b_i ~ U[0, 1]``.

    The weights are drawn once from ``seed`` on the CPU in float64 and then cast, so the same seed
    gives the same layer on every device. They are buffers (fixed, as ELM requires) unless
    ``trainable=True``, which makes them parameters (the BPQL baseline trains them).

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
        gen = torch.Generator(device="cpu")
        if seed is None:
            gen.manual_seed(int(torch.randint(0, 2**62, (1,)).item()))
        else:
            gen.manual_seed(int(seed))
        weight = torch.rand(num_hidden, in_features, generator=gen, dtype=torch.float64) * 2 - 1
        if activation == "rbf":
            bias = torch.rand(num_hidden, generator=gen, dtype=torch.float64)
            bias = bias * scale * scale  # widths: ||s - a||^2 scales as 1/scale^2 for a fixed sharpness
        else:
            weight = weight * scale
            bias = (torch.rand(num_hidden, generator=gen, dtype=torch.float64) * 2 - 1) * scale
        weight = weight.to(device=device, dtype=dtype)
        bias = bias.to(device=device, dtype=dtype)
        if trainable:
            self.weight = nn.Parameter(weight)
            self.bias = nn.Parameter(bias)
        else:
            self.register_buffer("weight", weight)
            self.register_buffer("bias", bias)

    def forward(self, x: Tensor) -> Tensor:
        """``H = h(x)`` of shape ``(..., num_hidden)``, computed in the layer's dtype."""
        x = x.to(self.weight.dtype)
        if self.activation == "rbf":
            sq_dist = (x.unsqueeze(-2) - self.weight).pow(2).sum(-1)
            return torch.exp(-self.bias * sq_dist)
        z = torch.nn.functional.linear(x, self.weight, self.bias)
        return torch.sigmoid(z) if self.activation == "sigmoid" else torch.tanh(z)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, num_hidden={self.num_hidden}, activation={self.activation!r}"


# --------------------------------------------------------------------------------------------
# eq. 13, 21-31: LSQI by SVD and the secular equation
# --------------------------------------------------------------------------------------------
def secular_equation(lam: float, s: Tensor, c: Tensor) -> float:
    """``phi(lam) = sum_i c_i / (s_i^2 + lam)^2`` with ``c_i = s_i^2 ||b~_i||^2`` (spec §2).

    ``phi(lam)`` is ``||beta(lam)||_F^2`` for the ridge solution
    ``beta(lam) = (H^T H + lam I)^-1 H^T T``; it decreases strictly on ``lam >= 0``.
    """
    return float((c / (s * s + lam) ** 2).sum())


def solve_secular_equation(s: Tensor, c: Tensor, alpha: float, *, rtol: float = 1e-13, max_iter: int = 200) -> float:
    """The unique ``lam* > 0`` with ``phi(lam*) = alpha^2`` (spec §2; paper eq. 27-31).

    Newton's method on ``f(lam) = 1/sqrt(phi(lam)) - 1/alpha``, which is increasing and nearly
    linear, safeguarded by bisection on the bracket ``[0, sqrt(r) max_i sqrt(c_i) / alpha]``
    (``f <= 0`` at the left end because the constraint is active, ``f >= 0`` at the right end).
    Every iterate stays in the bracket and the bracket shrinks, so the solver always terminates.
    Requires ``phi(0) > alpha^2``.
    """
    s = s.to(torch.float64).cpu()
    c = c.to(torch.float64).cpu()
    s2 = s * s
    lo = 0.0
    hi = math.sqrt(len(s)) * float(c.sqrt().max()) / alpha
    inv_alpha = 1.0 / alpha
    lam = 0.0
    for _ in range(max_iter):
        d = s2 + lam
        phi = float((c / d**2).sum())
        f = 1.0 / math.sqrt(phi) - inv_alpha
        if abs(f) <= rtol * inv_alpha:
            return lam
        if f < 0:
            lo = lam
        else:
            hi = lam
        # f'(lam) = phi^{-3/2} sum_i c_i / (s_i^2 + lam)^3
        fprime = float((c / d**3).sum()) / phi**1.5
        step = lam - f / fprime if fprime > 0 else math.nan
        lam = step if lo < step < hi else 0.5 * (lo + hi)
        if hi - lo <= 1e-15 * max(hi, 1e-300):
            return lam
    return lam


def lsqi(H: Tensor, T: Tensor, alpha: float, *, rcond: Optional[float] = None) -> Tuple[Tensor, float]:
    """Least squares with a quadratic inequality constraint (paper eq. 13, spec §2).

    Minimise ``||H beta - T||_F`` subject to ``||beta||_F <= alpha``:

    * SVD ``H = U S V^T`` with numerical rank ``r``; ``b~ = U^T T``;
    * the minimum-norm least-squares solution ``y_i = b~_i / s_i``; if ``||y||_F <= alpha`` the
      constraint is inactive and that is the answer, with ``lam = 0`` (the pinv solution);
    * otherwise ``lam*`` solves the secular equation ``phi(lam) = alpha^2`` and
      ``beta = V diag(s_i / (s_i^2 + lam*)) b~ = (H^T H + lam* I)^-1 H^T T``.

    Works for ``N < L`` and for rank-deficient ``H``.

    Args:
        H: hidden-layer matrix ``(N, L)``.
        T: targets ``(N, m)`` or ``(N,)``.
        alpha: the bound on ``||beta||_F``; must be positive and finite.

    Keyword Args:
        rcond: relative cut-off for the numerical rank (default ``max(N, L) * eps``).

    Returns:
        ``(beta, lam)``: ``beta`` of shape ``(L, m)`` (or ``(L,)`` for 1-D ``T``) in ``H``'s dtype,
        and the Lagrange multiplier ``lam`` (0.0 when the constraint is inactive).
    """
    alpha = float(alpha)
    if not math.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"alpha must be a positive finite number, got {alpha!r}")
    vector_target = isinstance(T, Tensor) and T.ndim == 1
    H = _as_float_matrix(H, "H")
    T = _as_float_matrix(T.unsqueeze(1) if vector_target else T, "T")
    if T.shape[0] != H.shape[0]:
        raise ValueError(f"H has {H.shape[0]} rows but T has {T.shape[0]}")
    U, s, Vh, b = _rank_revealing_svd(H, T, rcond)
    c = (s.unsqueeze(1) * b).pow(2).sum(1)  # ||s_i b~_i||^2
    y_norm2 = float((b / s.unsqueeze(1)).pow(2).sum())
    if y_norm2 <= alpha * alpha:
        lam = 0.0
    else:
        lam = solve_secular_equation(s, c, alpha)
    beta = Vh.mT @ ((s / (s * s + lam)).unsqueeze(1) * b)
    beta = beta.to(H.dtype)
    return (beta.squeeze(1) if vector_target else beta), lam


def _rank_revealing_svd(H: Tensor, T: Tensor, rcond: Optional[float]):
    """Thin SVD of H in float64, truncated to the numerical rank, and ``b~ = U_r^T T``."""
    H64 = H.to(torch.float64)
    U, s, Vh = torch.linalg.svd(H64, full_matrices=False)
    if rcond is None:
        rcond = max(H.shape) * torch.finfo(torch.float64).eps
    keep = s > rcond * s[0] if s.numel() else s > 0
    r = int(keep.sum())
    if r == 0:
        raise ValueError("H is zero: no direction to fit")
    U, s, Vh = U[:, :r], s[:r], Vh[:r]
    b = U.mT @ T.to(torch.float64)
    return U, s, Vh, b


# --------------------------------------------------------------------------------------------
# eq. 15-16: recursive least squares
# --------------------------------------------------------------------------------------------
class RecursiveLeastSquares(nn.Module):
    """The sequential phase of OS-ELM: recursive least squares on the output weights (eq. 15-16).

    It owns the covariance ``P`` (float64, symmetric positive definite) and updates an output weight
    matrix ``beta`` that the caller owns (an ``nn.Parameter`` of a Q-network, say), in place.

    One row ``h`` with target ``y`` (spec §3)::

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

    Args:
        num_features: ``L``, the number of hidden nodes.

    Keyword Args:
        forgetting: the forgetting factor ``lambda_f`` in ``(0, 1]``.
        max_trace: bound on ``trace(P)`` above which forgetting pauses (``None``: ``100 trace(P0)``).
        dtype: dtype of ``P`` (float64 unless you know better).
        device: where ``P`` lives.
    """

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

    # -- initialisation phase (spec §2) ------------------------------------------------------
    def initialize(self, H0: Tensor, T0: Tensor, *, alpha: Optional[float] = None) -> Tuple[Tensor, float]:
        """Set ``P0`` from an initial chunk and return ``(beta0, lam)`` (spec §2, eq. 13).

        * ``alpha=None``: original OS-ELM, ``beta0 = pinv(H0) T0`` and ``P0 = (H0^T H0)^-1``;
          this needs ``H0`` of full column rank ``L`` (so ``N0 >= L``), else ``ValueError``.
        * ``alpha`` given: LSQI (:func:`lsqi`), ``P0 = (H0^T H0 + lam I)^-1``; ``lam > 0`` when the
          constraint is active, which makes ``P0`` positive definite even when ``N0 < L``. If the
          constraint is inactive and ``H0`` is rank-deficient, the directions ``H0`` never excited get
          the variance ``1/s_r^2`` of the least-determined direction it did excite.

        Nothing changes if it raises.
        """
        H0 = _as_float_matrix(H0, "H0", cols=self.num_features)
        T0 = _as_float_matrix(T0, "T0")
        if T0.shape[0] != H0.shape[0]:
            raise ValueError(f"H0 has {H0.shape[0]} rows but T0 has {T0.shape[0]}")
        if alpha is not None:
            alpha = float(alpha)
            if not math.isfinite(alpha) or alpha <= 0:
                raise ValueError(f"alpha must be a positive finite number, got {alpha!r}")
        U, s, Vh, b = _rank_revealing_svd(H0, T0, None)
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

    # -- sequential phase (spec §3) ------------------------------------------------------------
    def update(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
        """Update ``P`` and ``beta`` in place from rows ``H (k, L)`` and targets ``Y (k, m)`` (eq. 15-16).

        ``beta`` is ``(L, m)``; it may be an ``nn.Parameter`` (the write is done under ``no_grad``).
        Every input is validated before anything is written: NaN/inf, a wrong shape or a
        non-floating dtype raises ``ValueError`` and leaves ``P`` and ``beta`` unchanged.
        """
        if not self._initialized:
            raise RuntimeError("RecursiveLeastSquares.update called before initialize()")
        L = self.num_features
        if not isinstance(beta, Tensor) or beta.ndim != 2 or beta.shape[0] != L:
            raise ValueError(f"beta must be a tensor of shape ({L}, m), got {getattr(beta, 'shape', type(beta))}")
        H = _as_float_matrix(H, "H", cols=L)
        Y = _as_float_matrix(Y, "Y", cols=beta.shape[1])
        if Y.shape[0] != H.shape[0]:
            raise ValueError(f"H has {H.shape[0]} rows but Y has {Y.shape[0]}")
        self._apply(beta, H, Y)

    def _apply(self, beta: Tensor, H: Tensor, Y: Tensor) -> None:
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

    def extra_repr(self) -> str:
        return f"num_features={self.num_features}, forgetting={self.forgetting}"


# --------------------------------------------------------------------------------------------
# the regressor
# --------------------------------------------------------------------------------------------
class OSELM(nn.Module):
    """Online sequential extreme learning machine: a regressor ``y = h(x) beta`` (spec §1-3).

    The hidden layer is random and fixed (:class:`RandomHiddenLayer`); ``beta`` is fitted in closed
    form, first on an initial chunk (:meth:`initialize`, eq. 13), then row by row or chunk by chunk
    (:meth:`partial_fit`, eq. 15-16). :meth:`state_dict` holds the hidden weights, ``beta`` and ``P``,
    so a loaded model continues exactly.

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
        >>> x = torch.linspace(-1, 1, 400, dtype=torch.float64).unsqueeze(1)
        >>> y = torch.sin(3 * x)
        >>> model = OSELM(1, 1, 30, seed=0)
        >>> lam = model.initialize(x[:50], y[:50], alpha=10.0)
        >>> for i in range(50, 400):
        ...     _ = model.partial_fit(x[i], y[i])
        >>> bool((model.predict(x) - y).abs().max() < 0.05)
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

    @property
    def P(self) -> Tensor:
        """The float64 covariance ``P`` (L x L)."""
        return self.rls.P

    @property
    def initialized(self) -> bool:
        return self.rls.initialized

    def hidden(self, X: Tensor) -> Tensor:
        """``H = h(X)``, shape ``(N, L)``."""
        X = _as_float_matrix(X, "X", cols=self.in_features)
        return self.hidden_layer(X)

    def initialize(self, X0: Tensor, T0: Tensor, *, alpha: Optional[float] = None) -> float:
        """Fit the initial chunk and return the LSQI multiplier ``lam`` (spec §2, eq. 13).

        ``alpha=None`` is the original OS-ELM start (``P0 = (H0^T H0)^-1``, needs ``N0 >= L``);
        with ``alpha`` the start is LSQI with ``P0 = (H0^T H0 + lam I)^-1``.
        """
        H0 = self.hidden(X0)
        T0 = _as_float_matrix(T0, "T0", cols=self.out_features)
        beta0, lam = self.rls.initialize(H0, T0, alpha=alpha)
        with torch.no_grad():
            self.beta.copy_(beta0)
        return lam

    def partial_fit(self, X: Tensor, T: Tensor) -> "OSELM":
        """Learn one row (1-D ``X``) or a chunk (2-D) by recursive least squares (eq. 15-16)."""
        H = self.hidden(X)  # finite: X was validated and every activation is bounded
        T = _as_float_matrix(T, "T", cols=self.out_features)
        if T.shape[0] != H.shape[0]:
            raise ValueError(f"X has {H.shape[0]} rows but T has {T.shape[0]}")
        rls = self.rls
        if not rls.initialized:
            raise RuntimeError("OSELM.partial_fit called before initialize()")
        rls._apply(self._buffers["beta"], H, T)
        return self

    def predict(self, X: Tensor) -> Tensor:
        """``h(X) beta``, shape ``(N, m)``."""
        return self.hidden(X) @ self.beta

    def forward(self, X: Tensor) -> Tensor:
        return self.predict(X)
