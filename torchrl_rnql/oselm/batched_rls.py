"""``N`` independent recursive least squares in one set of tensors (eq. 15-16): :class:`BatchedRLS`.

Learner ``n`` computes what :class:`~torchrl_rnql.oselm.RecursiveLeastSquares` (``"shared"``) or
:class:`~torchrl_rnql.oselm.PerActionRLS` (``"per_action"``) computes alone; the products are those
of :mod:`torchrl_rnql.oselm.batched` (results independent of ``N``). See docs/batched.md.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from torchrl_rnql.defaults import LEARNERS
from torchrl_rnql.oselm._dtype import KeepBufferDtypes
from torchrl_rnql.oselm.batched_ops import COVARIANCES, positive_int as _positive_int, prior_step, rank1_terms
from torchrl_rnql.oselm.rls import RecursiveLeastSquares

__all__ = ["BatchedRLS"]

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
        covariance: ``"shared"`` or ``"per_action"`` (the default, :data:`torchrl_rnql.defaults.LEARNERS`).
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
        >>> forgetful = BatchedRLS(2, 4, 2, covariance="shared", forgetting=0.75)  # K = min(4, floor(1 / 0.25)) = 4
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
        covariance: str = LEARNERS["rnql"]["covariance"],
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
        action of an active learner, an uninitialised active learner, ``h^T P h`` below ``-tol`` (as
        :func:`~torchrl_rnql.oselm.batched_ops.rank1_terms` refuses it) or a prior step whose Cholesky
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
        flat = None
        if self.covariance == "shared":
            P = self.P if every else self.P.index_select(0, idx)
        else:
            flat = torch.arange(0, N * A, A, device=h.device) + a if every else idx * A + a
            P = self.P.view(-1, L, L).index_select(0, flat)
        Ph, d, outer = rank1_terms(P, h, lf, range(N) if every else idx)
        b = beta.detach()
        b_sel = b if every else b.index_select(0, idx)
        taken = a.reshape(-1, 1, 1).expand(-1, L, 1)
        col = b_sel.gather(2, taken).squeeze(-1).to(dtype)  # (k, L): the taken column of each learner
        err = y - (h * col).sum(-1)
        with torch.no_grad():
            if lf != 1.0:
                new_col = (col + Ph * (err / d).unsqueeze(-1)).to(b.dtype)
                rows = torch.arange(N, device=h.device) if every else idx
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
            Pd, bd = prior_step(P_new.index_select(0, due_idx), bd, rho.to(P.dtype), who)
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
        def rows(m):
            return (idx[m] if idx is not None else m.nonzero().flatten()).tolist()

        if not bool(ready.all()):
            raise RuntimeError(f"BatchedRLS.update_taken: learners {rows(~ready)} are not initialized")
        if not bool(finite.all()):
            raise ValueError(f"h or y contains NaN or inf for learners {rows(~finite)}")
        raise ValueError(f"actions must lie in [0, {A}) (learners {rows(~inside)})")

    def extra_repr(self) -> str:
        return (f"num_learners={self.num_learners}, num_features={self.num_features}, "
                f"num_columns={self.num_columns}, covariance={self.covariance!r}, forgetting={self.forgetting}")
