"""N independent OS-ELM learners in one set of tensors: a learner dimension (torch only).

* :class:`BatchedRandomHiddenLayer`: ``N`` random hidden layers (eq. 10-11); layer ``i`` is
  bit-identical to ``RandomHiddenLayer(..., seed=seeds[i])``.
* :class:`BatchedRLS`: ``N`` recursive least squares (eq. 15-16), one covariance per learner
  (``"shared"``) or per learner and action (``"per_action"``), started per learner by the LSQI
  (eq. 13) of :meth:`RecursiveLeastSquares.initialize`.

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

from typing import Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from torchrl_rnql.oselm._checks import SAFETY_TOL
from torchrl_rnql.oselm._dtype import KeepBufferDtypes
from torchrl_rnql.oselm.hidden import ACTIVATIONS, RandomHiddenLayer
from torchrl_rnql.oselm.rls import RecursiveLeastSquares

__all__ = ["BatchedRLS", "BatchedRandomHiddenLayer", "batched_hidden_features", "batched_matvec",
           "batched_q_values", "per_learner", "slfn_gradient_step"]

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


def slfn_gradient_step(x: Tensor, H: Tensor, weight: Tensor, bias: Tensor, beta: Tensor, actions: Tensor,
                       step: Tensor, activation: str) -> Tuple[Tensor, Tensor, Tensor]:
    """``theta + step_n dQ_n(x_n, a_n) / dtheta`` for every learner's weights (new tensors).

    The exact derivatives of ``Q(x, a) = h(x) beta[:, a]`` (eq. 10-12) at ``x (N, in)`` with
    ``H = h(x) (N, L)``: ``h`` for ``beta``'s taken column and, through ``c = beta[:, a]``,
    ``c h (1 - h) x`` (sigmoid), ``c (1 - h^2) x`` (tanh) or, for RBF nodes ``exp(-b ||x - w||^2)``,
    ``2 c b h (x - w)`` and ``-c h ||x - w||^2`` for the hidden weights and biases.
    ``step (N,)`` is ``lr * delta`` for SGD on ``0.5 delta^2``. Returns ``(weight, bias, beta)``.
    """
    L = weight.shape[1]
    step = step.to(weight.dtype).unsqueeze(-1)
    taken = actions.reshape(-1, 1, 1).expand(-1, L, 1)
    col = beta.gather(2, taken).squeeze(-1)  # (N, L) = dQ/dh
    x, g = x.to(weight.dtype), step * col
    if activation == "rbf":
        diff = x.unsqueeze(1) - weight
        gh = g * H
        weight_new, bias_new = weight + (gh * 2 * bias).unsqueeze(-1) * diff, bias - gh * diff.pow(2).sum(-1)
    else:
        gz = g * (H * (1 - H) if activation == "sigmoid" else 1 - H * H)
        weight_new, bias_new = weight + gz.unsqueeze(-1) * x.unsqueeze(1), bias + gz
    return weight_new, bias_new, beta.scatter(2, taken, (col + step * H).unsqueeze(-1))


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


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


Learners = Union[None, Sequence[int], Tensor]


class BatchedRLS(KeepBufferDtypes, nn.Module):
    """``N`` independent recursive least squares on output weights ``beta (N, L, A)`` (eq. 15-16).

    ``covariance="shared"``: one ``P_n (L, L)`` per learner (:class:`RecursiveLeastSquares`);
    ``"per_action"``: one ``P_{n,a}`` per learner and action, updated only by the rows that took
    ``a`` (:class:`PerActionRLS`). ``P`` is float64, ``(N, L, L)`` or ``(N, A, L, L)``, and keeps its
    dtype through casts. Each learner has its own start (:meth:`initialize`), LSQI multiplier
    ``lam``, ``initialized`` flag and ``num_updates`` count (buffers, in the state_dict).

    **Forgetting.** ``forgetting < 1`` is the regularised forgetting of
    :class:`RecursiveLeastSquares` (docs/oselm.md, regularised forgetting), per covariance: every
    row divides ``P`` by ``lambda_f``, and every ``K = prior_period`` update calls of a covariance
    (``K = min(L, floor(1 / (1 - lambda_f)))``; per action, the calls that took that action) the
    prior's information ``rho I``, ``rho = K (1 - lambda_f) delta_n``, is added to ``P^-1`` and
    ``beta`` (all of ``beta_n`` with a shared ``P``, column ``a`` per action) shrinks accordingly.
    ``delta_n = L / max_trace`` is set per learner by :meth:`initialize` (``max_trace=None``:
    ``1e4 trace(P0_n)``). The buffers ``delta (N,)`` and ``since_prior`` (``(N,)`` or ``(N, A)``:
    update calls since the prior was last added) are in the state_dict. Learner ``n`` computes
    what a :class:`RecursiveLeastSquares` / :class:`PerActionRLS` with the same ``forgetting`` and
    ``max_trace`` computes from the same rows (within rounding), and the prior steps fall on the
    same calls. With ``forgetting=1.0`` none of this runs: the arithmetic is plain OS-ELM's.

    Args:
        num_learners: ``N``.
        num_features: ``L``, the number of hidden nodes.
        num_columns: ``A``, the number of output columns (actions).

    Keyword Args:
        covariance: ``"shared"`` or ``"per_action"``.
        forgetting: the forgetting factor ``lambda_f`` in ``(0, 1]`` (1: plain OS-ELM).
        max_trace: sets the prior precision ``delta = L / max_trace`` of regularised forgetting, as
            for :class:`RecursiveLeastSquares` (``None``: ``1e4 trace(P0)``, per learner).
        dtype: dtype of ``P``.
        device: where the state lives.

    Examples:
        >>> import torch
        >>> from torchrl_rnql.oselm.batched import BatchedRLS
        >>> rls = BatchedRLS(3, 4, 2, covariance="per_action")
        >>> H0, T0 = torch.rand(3, 10, 4, dtype=torch.float64), torch.rand(3, 10, 2, dtype=torch.float64)
        >>> beta, lam = rls.initialize(H0, T0, alpha=0.5)
        >>> beta.shape, lam.shape
        (torch.Size([3, 4, 2]), torch.Size([3]))
        >>> active = torch.tensor([True, False, True])
        >>> rls.update_taken(beta, torch.rand(3, 4, dtype=torch.float64), torch.tensor([0, 1, 1]),
        ...                  torch.rand(3, dtype=torch.float64), active)
        >>> rls.num_updates.tolist()
        [1, 0, 1]
        >>> forgetful = BatchedRLS(2, 4, 2, forgetting=0.75)  # K = min(4, floor(1 / 0.25)) = 4
        >>> beta, _ = forgetful.initialize(H0[:2], T0[:2], alpha=0.5)
        >>> for _ in range(5):
        ...     forgetful.update_taken(beta, torch.rand(2, 4, dtype=torch.float64), torch.tensor([0, 1]),
        ...                            torch.rand(2, dtype=torch.float64))
        >>> forgetful.prior_period, forgetful.since_prior.tolist()  # the prior was added at call 4
        (4, [1, 1])
    """

    _keep_dtype_buffers = ("P", "lam", "delta")

    def __init__(
        self,
        num_learners: int,
        num_features: int,
        num_columns: int,
        *,
        covariance: str = "shared",
        forgetting: float = 1.0,
        max_trace: Optional[float] = None,
        dtype: torch.dtype = torch.float64,
        device=None,
    ) -> None:
        super().__init__()
        N = _positive_int(num_learners, "num_learners")
        L = _positive_int(num_features, "num_features")
        A = _positive_int(num_columns, "num_columns")
        if covariance not in COVARIANCES:
            raise ValueError(f"covariance must be one of {COVARIANCES}, got {covariance!r}")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        # the single-learner class validates forgetting and max_trace and fixes the period K
        reference = RecursiveLeastSquares(L, forgetting=forgetting, max_trace=max_trace, dtype=torch.float64)
        self.num_learners, self.num_features, self.num_columns = N, L, A
        self.covariance, self.forgetting, self.max_trace = covariance, reference.forgetting, reference.max_trace
        self._period = reference.prior_period
        shape = (N, L, L) if covariance == "shared" else (N, A, L, L)
        self.register_buffer("P", torch.zeros(shape, dtype=dtype, device=device))
        self.register_buffer("lam", torch.zeros(N, dtype=torch.float64, device=device))
        self.register_buffer("initialized", torch.zeros(N, dtype=torch.bool, device=device))
        self.register_buffer("num_updates", torch.zeros(N, dtype=torch.int64, device=device))
        # regularised forgetting (unused when forgetting == 1): the prior precision per learner and the
        # update calls per covariance since the prior's information was last added
        self.register_buffer("delta", torch.zeros(N, dtype=torch.float64, device=device))
        self.register_buffer("since_prior", torch.zeros(shape[:-2], dtype=torch.int64, device=device))

    @property
    def prior_period(self) -> int:
        """``K``: each covariance adds the prior's information every ``K`` update calls (0 when ``lambda_f = 1``)."""
        return self._period

    @property
    def trace(self) -> Tensor:
        """``trace(P_n)`` per learner, ``(N,)``; per action, the mean over the actions (as :class:`PerActionRLS`)."""
        tr = self.P.diagonal(dim1=-2, dim2=-1).sum(-1)
        return tr if tr.ndim == 1 else tr.mean(-1)

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # the forgetting state is checked before anything is copied (torch checks the shapes)
        for name, ok, what in (
            ("delta", lambda t: bool((torch.isfinite(t) & (t >= 0)).all()), "finite numbers >= 0"),
            ("since_prior", lambda t: bool(((t >= 0) & (t < max(self._period, 1))).all()),
             f"integers in [0, {max(self._period, 1)}) (prior_period = {self._period})"),
        ):
            value = state_dict.get(prefix + name)
            if isinstance(value, Tensor) and value.shape == getattr(self, name).shape and not ok(value.detach()):
                raise ValueError(f"{prefix}{name}: expected {what}")
        super()._load_from_state_dict(state_dict, prefix, *args)

    def _learner_index(self, learners: Learners) -> Tensor:
        """``learners`` (None = all, a list of indices or a bool mask ``(N,)``) as int64 indices on the CPU."""
        N = self.num_learners
        if learners is None:
            return torch.arange(N)
        if isinstance(learners, Tensor) and learners.dtype == torch.bool:
            if learners.shape != (N,):
                raise ValueError(f"a learner mask must have shape ({N},), got {tuple(learners.shape)}")
            return learners.cpu().nonzero().flatten()
        idx = torch.as_tensor(learners, dtype=torch.int64).cpu().flatten()
        if idx.numel() == 0 or bool(((idx < 0) | (idx >= N)).any()) or idx.unique().numel() != idx.numel():
            raise ValueError(f"learners must be distinct indices in [0, {N}), got {idx.tolist()}")
        return idx

    # -- initialisation phase (eq. 13) ---------------------------------------------------------
    def initialize(self, H0: Tensor, T0: Tensor, alpha: Optional[float] = None, *,
                   learners: Learners = None) -> Tuple[Tensor, Tensor]:
        """Start learners from their initial chunks; return ``(beta0 (k, L, A), lam (k,))`` (eq. 13).

        ``H0`` is ``(k, N0, L)`` and ``T0`` ``(k, N0, A)`` for the ``k`` learners named by
        ``learners`` (None: all ``N``; else indices or a bool mask). Each runs
        :meth:`RecursiveLeastSquares.initialize` (``alpha=None``: the original OS-ELM start; else
        LSQI); per action, every ``P_{n,a}`` starts from that ``P0``. It also sets the learner's
        prior precision ``delta_n`` and restarts its ``since_prior`` counts. Nothing changes if it raises.
        """
        idx = self._learner_index(learners)
        k, L, A = idx.numel(), self.num_features, self.num_columns
        for name, x, cols in (("H0", H0, L), ("T0", T0, A)):
            if not isinstance(x, Tensor) or x.ndim != 3 or x.shape[0] != k or x.shape[2] != cols:
                raise ValueError(f"{name} must be a tensor of shape ({k}, N0, {cols}), got "
                                 f"{tuple(getattr(x, 'shape', ())) or type(x).__name__}")
        if H0.shape[1] != T0.shape[1]:
            raise ValueError(f"H0 has {H0.shape[1]} rows per learner but T0 has {T0.shape[1]}")
        rls = RecursiveLeastSquares(L, forgetting=self.forgetting, max_trace=self.max_trace,
                                    dtype=self.P.dtype, device=self.P.device)
        betas, lams, P0s, deltas = [], [], [], []
        for j, n in enumerate(idx.tolist()):
            try:
                beta0, lam = rls.initialize(H0[j], T0[j], alpha=alpha)
            except ValueError as err:
                raise ValueError(f"learner {n}: {err}") from err
            betas.append(beta0)
            lams.append(lam)
            P0s.append(rls.P.clone())
            deltas.append(rls.prior_precision)
        dev = self.P.device
        P0 = torch.stack(P0s)
        index = idx.to(dev)
        with torch.no_grad():
            if self.covariance == "shared":
                self.P.index_copy_(0, index, P0)
            else:
                self.P.index_copy_(0, index, P0.unsqueeze(1).expand(-1, A, L, L))
            lam = torch.tensor(lams, dtype=torch.float64, device=dev)
            self.lam.index_copy_(0, index, lam)
            self.initialized.index_fill_(0, index, True)
            self.num_updates.index_fill_(0, index, 0)
            self.delta.index_copy_(0, index, torch.tensor(deltas, dtype=torch.float64, device=dev))
            self.since_prior.index_fill_(0, index, 0)
        return torch.stack(betas), lam

    # -- sequential phase (eq. 15-16) ---------------------------------------------------------------
    def update_taken(self, beta: Tensor, h: Tensor, actions: Tensor, y: Tensor,
                     active: Optional[Tensor] = None) -> None:
        """One row per active learner, whose target differs from ``h beta`` only in the taken column.

        For each learner ``n`` with ``active[n]`` (None: all): ``P`` is ``P_n`` (shared) or
        ``P_{n, a_n}`` (per action), ``d = lambda_f + h^T P h``, ``err = y_n - h beta[n, :, a_n]``,
        then ``P <- (P - g g^T) / lambda_f`` with ``g = P h / sqrt(d)`` and
        ``beta[n, :, a_n] += P h err / d``; the untaken columns have zero error (shared: as
        :meth:`RecursiveLeastSquares.update_taken`). With ``lambda_f < 1``, a covariance's ``K``-th
        call since its last prior step then adds the prior's information (class docstring).

        ``beta (N, L, A)`` is written in place (under ``no_grad``); ``h (N, L)``, ``actions (N,)``
        int64, ``y (N,)``, ``active (N,)`` bool. Inactive learners are not read beyond their shape
        and stay unchanged bit for bit. A wrong shape, dtype or device, a NaN/inf or out-of-range
        action of an active learner, an uninitialised active learner, ``d <= 0`` (with forgetting:
        ``h^T P h`` below ``-tol``, as the single class refuses it) or a prior step whose Cholesky
        factorisation fails raises (``ValueError``, ``RuntimeError``) and changes nothing: no ``P``,
        ``beta`` or counter of any learner.
        """
        self.update_taken_checked(beta, h, actions, y, self._check_taken(beta, h, actions, y, active))

    def update_taken_checked(self, beta: Tensor, h: Tensor, actions: Tensor, y: Tensor, idx: Optional[Tensor]) -> None:
        """:meth:`update_taken` on inputs already validated, for the learners ``idx`` (int64 indices;
        None: all): what :class:`~torchrl_rnql.batched.BatchedRNQLUpdater` calls after checking its
        batch. The numerical safety check (``d``) and the all-or-nothing writes remain."""
        if idx is not None and idx.numel() == 0:
            return
        N, L, A, dtype, lf = self.num_learners, self.num_features, self.num_columns, self.P.dtype, self.forgetting
        every = idx is None
        h, a, y = h.detach().to(dtype), actions, y.detach().to(dtype)
        if not every:
            h, a, y = h.index_select(0, idx), a.index_select(0, idx), y.index_select(0, idx)
        rows = torch.arange(N, device=h.device) if every else idx
        flat = None
        if self.covariance == "shared":
            P = self.P if every else self.P.index_select(0, idx)
        else:
            flat = rows * A + a
            P = self.P.view(-1, L, L).index_select(0, flat)
        Ph = batched_matvec(P, h)
        q = (h * Ph).sum(-1)
        d = lf + q
        if lf == 1.0:
            safe = (d > 0) & torch.isfinite(d)
        else:  # RecursiveLeastSquares's check: h^T P h >= 0 up to rounding
            safe = (q >= -SAFETY_TOL * (lf + q.abs())) & torch.isfinite(q)
        if not bool(safe.all()):
            what = "1 + h^T P h <= 0" if lf == 1.0 else "h^T P h < 0: P is not positive definite along h"
            raise ValueError(f"update is numerically unsafe ({what} or not finite) for learners "
                             f"{rows[~safe].tolist()}; nothing changed")
        b = beta.detach()
        b_sel = b if every else b.index_select(0, idx)
        taken = a.reshape(-1, 1, 1).expand(-1, L, 1)
        col = b_sel.gather(2, taken).squeeze(-1).to(dtype)  # (k, L): the taken column of each learner
        err = y - (h * col).sum(-1)
        g = Ph * (1.0 / d.sqrt()).unsqueeze(-1)
        with torch.no_grad():
            # g_i g_j == g_j g_i bit for bit: P stays exactly symmetric
            outer = g.unsqueeze(-1) * g.unsqueeze(-2)
            if lf != 1.0:
                new_col = (col + Ph * (err / d).unsqueeze(-1)).to(b.dtype)
                self._forgetting_update(P, outer, b, b_sel, new_col, taken, idx, rows, flat)
                return
            if every and self.covariance == "shared":
                self.P.sub_(outer)
            else:  # P - outer, written in place into the selected matrices
                self.P.view(-1, L, L).index_add_(0, idx if self.covariance == "shared" else flat, outer, alpha=-1)
            b_sel.scatter_(2, taken, (col + Ph * (err / d).unsqueeze(-1)).to(b.dtype).unsqueeze(-1))
            if every:
                self.num_updates.add_(1)
            else:
                b.index_copy_(0, idx, b_sel)
                self.num_updates.index_add_(0, idx, torch.ones_like(idx))

    def _forgetting_update(self, P: Tensor, outer: Tensor, b: Tensor, b_sel: Tensor, new_col: Tensor,
                           taken: Tensor, idx: Optional[Tensor], rows: Tensor, flat: Optional[Tensor]) -> None:
        """The rows' update with ``lambda_f < 1`` and the prior steps that are due: all computed, then written.

        ``P`` (k, L, L) are the selected covariances, ``outer`` their ``g g^T``, ``new_col`` (k, L) the
        updated taken columns; ``idx`` the active learners (None: all), ``rows`` their indices and
        ``flat`` (per action) the indices of their ``P_{n, a_n}`` in ``P.view(-1, L, L)``.
        """
        L, lf, K, shared = self.num_features, self.forgetting, self._period, self.covariance == "shared"
        every = idx is None
        if shared:
            since = self.since_prior if every else self.since_prior.index_select(0, idx)
        else:
            since = self.since_prior.view(-1).index_select(0, flat)
        due = since + 1 >= K
        since_new = torch.where(due, torch.zeros_like(since), since + 1)
        due_idx = due.nonzero().flatten()
        # Without a prior step nothing can fail from here on: the module's own P and beta are updated in
        # place. With one, they are written only once it has succeeded. (P and b_sel are copies unless
        # every learner is active; the shared P then is the module's own.)
        final = not due_idx.numel()
        P_new = (P.sub_(outer) if (P is not self.P or final) else torch.sub(P, outer)).div_(lf)  # exactly symmetric
        b_new = (b_sel.scatter_ if (b_sel is not b or final) else b_sel.scatter)(2, taken, new_col.unsqueeze(-1))
        if not final:  # RecursiveLeastSquares._add_prior on the covariances whose K-th call this is
            who = rows.index_select(0, due_idx)
            rho = (K * (1.0 - lf)) * self.delta.index_select(0, who)
            if shared:
                bd = b_new.index_select(0, due_idx).to(P.dtype)
            else:
                bd = new_col.index_select(0, due_idx).to(P.dtype)
            Pd, bd = self._add_prior(P_new.index_select(0, due_idx), bd, rho.to(P.dtype), who)
            P_new.index_copy_(0, due_idx, Pd)
            if shared:
                b_new.index_copy_(0, due_idx, bd.to(b.dtype))
            else:
                b_due = b_new.index_select(0, due_idx).scatter(2, taken.index_select(0, due_idx),
                                                              bd.to(b.dtype).unsqueeze(-1))
                b_new.index_copy_(0, due_idx, b_due)
        # everything is computed: write it
        if P_new is self.P:
            pass
        elif shared and every:
            self.P.copy_(P_new)
        elif shared:
            self.P.index_copy_(0, idx, P_new)
        else:
            self.P.view(-1, L, L).index_copy_(0, flat, P_new)
        if shared and every:
            self.since_prior.copy_(since_new)
        elif shared:
            self.since_prior.index_copy_(0, idx, since_new)
        else:
            self.since_prior.view(-1).index_copy_(0, flat, since_new)
        if every:
            if b_new is not b:
                b.copy_(b_new)
            self.num_updates.add_(1)
        else:
            b.index_copy_(0, idx, b_new)
            self.num_updates.index_add_(0, idx, torch.ones_like(idx))

    @staticmethod
    def _add_prior(P: Tensor, b: Tensor, rho: Tensor, who: Tensor) -> Tuple[Tensor, Tensor]:
        """:meth:`RecursiveLeastSquares._add_prior` for ``k`` covariances at once: new ``(P, b)``, nothing written.

        ``P (k, L, L)``, ``b (k, L, A)`` (shared) or ``(k, L)`` (a column), ``rho (k,)``:
        ``P_new = C (I + rho C^T C)^-1 C^T`` from ``P = C C^T``, symmetrised exactly, and
        ``b - rho P_new b``. ``who`` names the learners in the error if a factorisation fails.
        The matrix products are batched ``matmul``s over ``(k, L, L)`` and ``P_new b`` is
        :func:`batched_matvec`, so each covariance's result does not depend on ``k``.
        """
        C, info = torch.linalg.cholesky_ex(P)
        M = torch.matmul(C.mT, C).mul_(rho.view(-1, 1, 1))
        M.diagonal(dim1=-2, dim2=-1).add_(1.0)
        N, info_m = torch.linalg.cholesky_ex(M)  # M >= I: fails only on NaN
        bad = (info != 0) | (info_m != 0)
        if bool(bad.any()):
            raise ValueError(
                "update is numerically unsafe: P is not positive definite or not finite (its Cholesky "
                f"factorisation failed while adding the prior's information) for learners {who[bad].tolist()}; "
                "nothing changed"
            )
        Gt = torch.linalg.solve_triangular(N, C.mT, upper=False)
        P_new = torch.matmul(Gt.mT, Gt)
        P_new = torch.add(P_new, P_new.mT).mul_(0.5)
        if b.ndim == 2:
            Pb = batched_matvec(P_new, b)
            return P_new, b - rho.unsqueeze(-1) * Pb
        Pb = batched_matvec(P_new.unsqueeze(1), b.mT).mT  # (k, L, A): column by column
        return P_new, b - rho.view(-1, 1, 1) * Pb

    def _check_taken(self, beta, h, actions, y, active) -> Optional[Tensor]:
        """Validate :meth:`update_taken`'s inputs; the active learners' indices (None: all are active)."""
        N, L, A = self.num_learners, self.num_features, self.num_columns
        dev = self.P.device
        for name, x, shape in (("beta", beta, (N, L, A)), ("h", h, (N, L)), ("y", y, (N,))):
            if not isinstance(x, Tensor) or tuple(x.shape) != shape or not x.is_floating_point():
                raise ValueError(f"{name} must be a floating tensor of shape {shape}, got "
                                 f"{getattr(x, 'dtype', type(x).__name__)} {tuple(getattr(x, 'shape', ()))}")
        if not isinstance(actions, Tensor) or actions.shape != (N,) or actions.dtype != torch.int64:
            raise ValueError(f"actions must be an int64 tensor of shape ({N},), got {getattr(actions, 'shape', actions)}")
        if active is not None and (not isinstance(active, Tensor) or active.dtype != torch.bool
                                   or active.shape != (N,)):
            raise ValueError(f"active must be a bool tensor of shape ({N},) or None, got {getattr(active, 'shape', active)}")
        for name, x in (("beta", beta), ("h", h), ("actions", actions), ("y", y), ("active", active)):
            if x is not None and x.device != dev:
                raise ValueError(f"{name} is on {x.device} but P is on {dev}: move the inputs or the module")
        idx = None
        if active is not None and not bool(active.all()):
            idx = active.nonzero().flatten()
            h, actions, y, ready = h[idx], actions[idx], y[idx], self.initialized[idx]
        else:
            ready = self.initialized
        finite = torch.isfinite(h.sum(-1) + y)
        inside = (actions >= 0) & (actions < A)
        if bool((ready & finite & inside).all()):  # one host synchronisation when all is well
            return idx
        rows = (lambda m: (idx[m] if idx is not None else m.nonzero().flatten()).tolist())
        if not bool(ready.all()):
            raise RuntimeError(f"BatchedRLS.update_taken: learners {rows(~ready)} are not initialized")
        if not bool(finite.all()):
            raise ValueError(f"h or y contains NaN or inf for learners {rows(~finite)}")
        raise ValueError(f"actions must lie in [0, {A}) (learners {rows(~inside)})")

    def extra_repr(self) -> str:
        return (f"num_learners={self.num_learners}, num_features={self.num_features}, "
                f"num_columns={self.num_columns}, covariance={self.covariance!r}, forgetting={self.forgetting}")
