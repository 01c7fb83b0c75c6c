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
(``P <- P - g g^T`` with ``g = P h / sqrt(d)``, ``beta += P h err / d``, ``d = 1 + h^T P h``).
See docs/batched.md.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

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

    Only ``forgetting=1.0`` (plain OS-ELM) is supported for now.

    Args:
        num_learners: ``N``.
        num_features: ``L``, the number of hidden nodes.
        num_columns: ``A``, the number of output columns (actions).

    Keyword Args:
        covariance: ``"shared"`` or ``"per_action"``.
        forgetting: must be 1.0.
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
    """

    _keep_dtype_buffers = ("P", "lam")

    def __init__(
        self,
        num_learners: int,
        num_features: int,
        num_columns: int,
        *,
        covariance: str = "shared",
        forgetting: float = 1.0,
        dtype: torch.dtype = torch.float64,
        device=None,
    ) -> None:
        super().__init__()
        N = _positive_int(num_learners, "num_learners")
        L = _positive_int(num_features, "num_features")
        A = _positive_int(num_columns, "num_columns")
        if covariance not in COVARIANCES:
            raise ValueError(f"covariance must be one of {COVARIANCES}, got {covariance!r}")
        if float(forgetting) != 1.0:
            raise ValueError(
                f"BatchedRLS supports only forgetting=1.0 (plain OS-ELM) for now, got {forgetting!r}; "
                "use RecursiveLeastSquares / PerActionRLS one learner at a time for forgetting < 1"
            )
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        self.num_learners, self.num_features, self.num_columns = N, L, A
        self.covariance, self.forgetting = covariance, 1.0
        shape = (N, L, L) if covariance == "shared" else (N, A, L, L)
        self.register_buffer("P", torch.zeros(shape, dtype=dtype, device=device))
        self.register_buffer("lam", torch.zeros(N, dtype=torch.float64, device=device))
        self.register_buffer("initialized", torch.zeros(N, dtype=torch.bool, device=device))
        self.register_buffer("num_updates", torch.zeros(N, dtype=torch.int64, device=device))

    @property
    def trace(self) -> Tensor:
        """``trace(P_n)`` per learner, ``(N,)``; per action, the mean over the actions (as :class:`PerActionRLS`)."""
        tr = self.P.diagonal(dim1=-2, dim2=-1).sum(-1)
        return tr if tr.ndim == 1 else tr.mean(-1)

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
        LSQI); per action, every ``P_{n,a}`` starts from that ``P0``. Nothing changes if it raises.
        """
        idx = self._learner_index(learners)
        k, L, A = idx.numel(), self.num_features, self.num_columns
        for name, x, cols in (("H0", H0, L), ("T0", T0, A)):
            if not isinstance(x, Tensor) or x.ndim != 3 or x.shape[0] != k or x.shape[2] != cols:
                raise ValueError(f"{name} must be a tensor of shape ({k}, N0, {cols}), got "
                                 f"{tuple(getattr(x, 'shape', ())) or type(x).__name__}")
        if H0.shape[1] != T0.shape[1]:
            raise ValueError(f"H0 has {H0.shape[1]} rows per learner but T0 has {T0.shape[1]}")
        rls = RecursiveLeastSquares(L, dtype=self.P.dtype, device=self.P.device)
        betas, lams, P0s = [], [], []
        for j, n in enumerate(idx.tolist()):
            try:
                beta0, lam = rls.initialize(H0[j], T0[j], alpha=alpha)
            except ValueError as err:
                raise ValueError(f"learner {n}: {err}") from err
            betas.append(beta0)
            lams.append(lam)
            P0s.append(rls.P.clone())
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
        return torch.stack(betas), lam

    # -- sequential phase (eq. 15-16) ---------------------------------------------------------------
    def update_taken(self, beta: Tensor, h: Tensor, actions: Tensor, y: Tensor,
                     active: Optional[Tensor] = None) -> None:
        """One row per active learner, whose target differs from ``h beta`` only in the taken column.

        For each learner ``n`` with ``active[n]`` (None: all): ``P`` is ``P_n`` (shared) or
        ``P_{n, a_n}`` (per action), ``d = 1 + h^T P h``, ``err = y_n - h beta[n, :, a_n]``, then
        ``P <- P - g g^T`` with ``g = P h / sqrt(d)`` and ``beta[n, :, a_n] += P h err / d``; the
        untaken columns have zero error (shared: as :meth:`RecursiveLeastSquares.update_taken`).

        ``beta (N, L, A)`` is written in place (under ``no_grad``); ``h (N, L)``, ``actions (N,)``
        int64, ``y (N,)``, ``active (N,)`` bool. Inactive learners are not read beyond their shape
        and stay unchanged bit for bit. A wrong shape, dtype or device, a NaN/inf or out-of-range
        action of an active learner, an uninitialised active learner or ``d <= 0`` raises
        (``ValueError``, ``RuntimeError``) and changes nothing.
        """
        idx = self._check_taken(beta, h, actions, y, active)
        if idx is not None and idx.numel() == 0:
            return
        N, L, A, dtype = self.num_learners, self.num_features, self.num_columns, self.P.dtype
        every = idx is None
        h, a, y = h.detach().to(dtype), actions, y.detach().to(dtype)
        if not every:
            h, a, y = h.index_select(0, idx), a.index_select(0, idx), y.index_select(0, idx)
        rows = torch.arange(N, device=h.device) if every else idx
        if self.covariance == "shared":
            P = self.P if every else self.P.index_select(0, idx)
        else:
            flat = rows * A + a
            P = self.P.view(-1, L, L).index_select(0, flat)
        Ph = batched_matvec(P, h)
        d = 1.0 + (h * Ph).sum(-1)
        if not bool((d > 0).all() & torch.isfinite(d).all()):
            bad = ~(torch.isfinite(d) & (d > 0))
            raise ValueError(f"update is numerically unsafe (1 + h^T P h <= 0 or not finite) for learners "
                             f"{rows[bad].tolist()}; nothing changed")
        b = beta.detach()
        b_sel = b if every else b.index_select(0, idx)
        taken = a.reshape(-1, 1, 1).expand(-1, L, 1)
        col = b_sel.gather(2, taken).squeeze(-1).to(dtype)  # (k, L): the taken column of each learner
        err = y - (h * col).sum(-1)
        g = Ph * (1.0 / d.sqrt()).unsqueeze(-1)
        with torch.no_grad():
            # g_i g_j == g_j g_i bit for bit: P stays exactly symmetric
            outer = g.unsqueeze(-1) * g.unsqueeze(-2)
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
                f"num_columns={self.num_columns}, covariance={self.covariance!r}")
