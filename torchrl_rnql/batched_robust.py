"""The robust RNQL preset for ``N`` learners at once (docs/robust.md, docs/batched.md).

- :class:`BatchedFittedQUpdater`: the fitted-Q refits of the robust preset for the learners of a
  :class:`~torchrl_rnql.batched.BatchedOSELMQNet`: a replay ring and per-action Gram matrices per
  learner, one transition per learner and step, and each learner's refits on its own schedule.
  :class:`~torchrl_rnql.robust.FittedQUpdater` is its ``N = 1`` case, over a TorchRL loss's
  parameters (:class:`~torchrl_rnql.robust.OneLearnerView`).
- :class:`BatchedEGreedy`: the preset's epsilon-greedy schedule per learner, from its own generator.
- :func:`make_batched_robust_learner`: the preset's network (input scale folded into the hidden
  weights), updater and exploration for a list of seeds.

A learner of the batch computes what :class:`~torchrl_rnql.robust.FittedQUpdater` computes when it is
given the same transitions one at a time, bit for bit (``tests/test_batched_robust.py``).
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor

from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_rnql.batched import BatchedLearner, BatchedOSELMQNet, _BatchedUpdater
from torchrl_rnql.batched_common import UniformStreams, per_learner_values
from torchrl_rnql.oselm._checks import check_state_tensor
from torchrl_rnql.oselm._dtype import KeepBufferDtypes
from torchrl_rnql.oselm.batched import batched_hidden_features, batched_q_values
from torchrl_rnql.oselm.hidden import hidden_features
from torchrl_rnql.robust import (ROBUST, RobustPreset, check_refit_options, fitted_q_sweeps, input_scale_tensor,
                                 next_features, preset_with, refit_due)

__all__ = ["BatchedEGreedy", "BatchedFittedQUpdater", "make_batched_robust_learner"]


class BatchedEGreedy(UniformStreams, KeepBufferDtypes, TensorDictModuleBase):
    """Epsilon-greedy exploration for ``N`` learners, each with its own schedule and generator.

    Learner ``i`` takes a uniformly random action with probability ``eps_i`` and the greedy one (the
    first maximum) otherwise; ``eps_i`` falls linearly from ``eps_init`` to ``eps_end`` over
    ``eps_frames`` of its own frames (:meth:`step`), as TorchRL's ``EGreedyModule`` anneals. Each
    call takes two uniforms per learner (and row) from its stream (:class:`UniformStreams`): the
    coin, then the random action ``floor(u A)``. In a mode other than ``RANDOM`` (or unset) it writes
    the greedy action and draws nothing.

    Args:
        seeds: one seed per learner.

    Keyword Args:
        eps_init, eps_end: each one number or ``N`` numbers in [0, 1], ``eps_end <= eps_init``.
        eps_frames (int): the frames of the linear schedule.
        block_size, action_value_key, action_key, device: as :class:`~torchrl_rnql.batched.BatchedBoltzmann`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_rnql.batched_robust import BatchedEGreedy
        >>> explore = BatchedEGreedy([0, 1], eps_frames=100)
        >>> explore.step(50, active=torch.tensor([True, False]))
        >>> explore.eps.tolist()
        [0.525, 1.0]
    """

    _keep_dtype_buffers = ("eps_init", "eps_end", "eps", "_uniforms")

    def __init__(self, seeds: Sequence[int], *, eps_init=1.0, eps_end=0.05, eps_frames: int = 10_000,
                 block_size: int = 256, action_value_key: NestedKey = "action_value",
                 action_key: NestedKey = "action", device=None) -> None:
        super().__init__()
        seeds, n = [int(s) for s in seeds], len(seeds)
        e0, e1 = per_learner_values(eps_init, n, "eps_init"), per_learner_values(eps_end, n, "eps_end")
        if n < 1 or int(block_size) < 1 or isinstance(eps_frames, bool) or int(eps_frames) != eps_frames \
                or eps_frames < 1:
            raise ValueError(f"need at least one seed, block_size >= 1 and eps_frames a positive integer, got "
                             f"{n} seeds, block_size={block_size}, eps_frames={eps_frames!r}")
        if not bool(((e1 >= 0) & (e1 <= e0) & (e0 <= 1)).all()):
            raise ValueError("epsilons must satisfy 0 <= eps_end <= eps_init <= 1")
        self.num_learners, self.seeds, self.block_size = n, seeds, int(block_size)
        self.eps_frames = int(eps_frames)
        self.in_keys, self.out_keys = [action_value_key], [action_key]
        self.action_value_key, self.action_key = action_value_key, action_key
        for name, value in (("eps_init", e0), ("eps_end", e1), ("eps", e0)):
            self.register_buffer(name, value.clone().to(device))
        self.register_buffer("frames", torch.zeros(n, dtype=torch.int64, device=device))
        self._init_streams(device)

    def step(self, frames: int = 1, active: Optional[Tensor] = None) -> None:
        """Advance the schedule of every learner (or of those with ``active[i]``) by ``frames`` frames."""
        if active is None:
            self.frames.add_(int(frames))
        else:
            self.frames.add_(active.to(self.frames.device), alpha=int(frames))
        left = (1.0 - self.frames.to(torch.float64) / self.eps_frames).clamp_min(0.0)
        self.eps.copy_(self.eps_end + (self.eps_init - self.eps_end) * left)

    def sample(self, action_value: Tensor) -> Tensor:
        """An action per learner (and row): random with probability ``eps_i``, else the greedy one."""
        if action_value.shape[0] != self.num_learners or action_value.ndim not in (2, 3):
            raise ValueError(f"action_value must be ({self.num_learners}, [B,] A), got {tuple(action_value.shape)}")
        A, rows = action_value.shape[-1], action_value[0].numel() // action_value.shape[-1]
        u = self.uniforms(2 * rows).to(action_value.device).reshape(self.num_learners, rows, 2)
        u = u.reshape(*action_value.shape[:-1], 2)
        eps = self.eps.to(action_value.device).view(-1, *([1] * (action_value.ndim - 2)))
        random = (u[..., 1] * A).long().clamp_max(A - 1)
        return torch.where(u[..., 0] < eps, random, action_value.argmax(-1))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self.action_value_key)
        explore = exploration_type() in (ExplorationType.RANDOM, None)
        return tensordict.set(self.action_key, self.sample(q) if explore else q.argmax(-1))


UNBOUNDED = 1e10
"""A space bound of this magnitude or more counts as no bound (``Box`` spaces write ``inf``, or float32's
largest number, for an unbounded entry)."""


def bounds_scale(low, high) -> torch.Tensor:
    """``input_scale="auto"``'s rule for the bounded entries of an observation space: ``max(|low_i|, |high_i|)``
    where both bounds are finite (below :data:`UNBOUNDED`), NaN where not (those entries take their scale
    from the first frames instead: :class:`BatchedFittedQUpdater`, ``input_scale``).

    Examples:
        >>> import gymnasium as gym
        >>> space = gym.make("CartPole-v1").observation_space
        >>> [round(v, 3) for v in bounds_scale(space.low, space.high).tolist()]
        [4.8, nan, 0.419, nan]
    """
    low = torch.as_tensor(low, dtype=torch.float64).flatten()
    high = torch.as_tensor(high, dtype=torch.float64).flatten()
    if low.shape != high.shape:
        raise ValueError(f"observation bounds: low and high differ in shape ({tuple(low.shape)}, {tuple(high.shape)})")
    scale = torch.maximum(low.abs(), high.abs())
    bounded = torch.isfinite(scale) & (scale < UNBOUNDED) & (scale > 0)
    return torch.where(bounded, scale, torch.full_like(scale, float("nan")))


class BatchedFittedQUpdater(_BatchedUpdater):
    """The robust preset's fitted-Q refits for ``N`` learners, one transition per learner and step.

    Each learner keeps its own replay ring of ``capacity`` transitions (observations, float64) and
    its per-action Gram matrices ``G_a = H_a^T H_a`` (float64, ``(N, A, L, L)``). A learner's stored
    frames count since its last refit; when they reach
    ``max(refit_every, ceil(refit_fraction * replay size))`` it refits: ``sweeps`` fitted-Q sweeps
    over its whole replay, each with the TD(0) targets of the previous beta frozen, then
    ``beta_a = (G_a + ridge I)^-1 H_a^T y_a`` per action by Cholesky. The rows stored since the last
    refit join the Gram matrices then (a row pushed out of a full ring leaves them when it is
    overwritten), so a step that does not refit costs a few indexed writes. Inactive learners
    (``active[i]`` False: frozen, converged) store nothing and do not refit: their state stays
    unchanged bit for bit. A batch is checked whole before anything is written (shapes, dtypes,
    devices, NaN/inf, actions out of range: :class:`ValueError` naming the learners), and a step
    that refits is applied whole or not at all: a refit whose beta is not finite raises
    :class:`~torchrl_rnql.errors.DivergenceError` (``learners`` names it) with every learner's state as
    before the step, so a caller may stop that learner and take the step again without it.

    Args:
        net (BatchedOSELMQNet): the learners' network (fixed hidden layers, sigmoid or tanh nodes).

    Keyword Args:
        gamma, ridge, refit_every, refit_fraction, sweeps, capacity, ridge_per_row, polyak, rls_between: the
            fields of :data:`~torchrl_rnql.robust.ROBUST` (``gamma`` is rounded to float32, as TorchRL's TD(0)
            estimator holds it for :class:`~torchrl_rnql.robust.FittedQUpdater`). ``rls_between``: after a
            learner's first refit, each of its transitions also takes a recursive least-squares step on its
            action's column from ``P_a = (G_a + ridge I)^-1`` of the last refit (``P``, ``(N, A, L, L)``).
        observation_key: the observation entry of a batch.

    :meth:`step` returns ``td_error`` (the TD error of the transition before it is stored), ``q_value``,
    ``initialized`` (refitted at least once) and ``refit`` (refitted at this step), each ``(N,)``.
    """

    _keep_dtype_buffers = ("obs", "next_obs", "reward", "gram", "P", "input_scale")

    def __init__(self, net: BatchedOSELMQNet, *, gamma: float = ROBUST.gamma, ridge: float = ROBUST.ridge,
                 refit_every: int = ROBUST.refit_every, refit_fraction: float = ROBUST.refit_fraction,
                 sweeps: int = ROBUST.sweeps, capacity: int = ROBUST.capacity,
                 ridge_per_row: float = ROBUST.ridge_per_row, polyak: float = ROBUST.polyak,
                 rls_between: bool = ROBUST.rls_between, observation_key: NestedKey = "observation") -> None:
        super().__init__(net, gamma, observation_key)
        if net.trainable_hidden:
            raise ValueError("robust RNQL keeps the hidden layer fixed: build the net with trainable_hidden=False")
        check_refit_options(ridge=ridge, refit_every=refit_every, refit_fraction=refit_fraction, sweeps=sweeps,
                            capacity=capacity, ridge_per_row=ridge_per_row, polyak=polyak)
        # gamma as FittedQUpdater reads it from TorchRL's TD(0) estimator, which holds it in float32
        self.gamma = float(torch.tensor(self.gamma, dtype=torch.float32))
        self.ridge, self.refit_every, self.refit_fraction = float(ridge), int(refit_every), float(refit_fraction)
        self.sweeps, self.capacity = int(sweeps), int(capacity)
        self.ridge_per_row, self.polyak, self.rls_between = float(ridge_per_row), float(polyak), bool(rls_between)
        N, L, A, d, dev = net.num_learners, net.num_hidden, net.num_actions, net.in_features, net.beta.device
        f64 = dict(dtype=torch.float64, device=dev)
        self.register_buffer("obs", torch.zeros(N, self.capacity, d, **f64))
        self.register_buffer("next_obs", torch.zeros(N, self.capacity, d, **f64))
        self.register_buffer("reward", torch.zeros(N, self.capacity, **f64))
        self.register_buffer("action", torch.zeros(N, self.capacity, dtype=torch.int64, device=dev))
        self.register_buffer("terminated", torch.zeros(N, self.capacity, dtype=torch.bool, device=dev))
        self.register_buffer("gram", torch.zeros(N, A, L, L, **f64))
        # rls_between: per learner and action, P_a = (G_a + ridge I)^-1 of the last refit, then RLS-updated
        P = torch.eye(L, **f64).expand(N, A, L, L) / self.ridge if self.rls_between else torch.zeros(0, **f64)
        self.register_buffer("P", P.clone())
        # the scale folded into each learner's hidden weights, per input entry (1: none); NaN until the
        # learner's first refit, which takes it from its replay (input_scale="auto", :meth:`_scale_from_replay`)
        self.register_buffer("input_scale", torch.ones(N, d, **f64))
        # per learner: frames stored (all time), frames whose rows are in the Gram matrices, frames since
        # the last refit, refits done
        self.register_buffer("counters", torch.zeros(N, 4, dtype=torch.int64, device=dev))

    @property
    def initialized(self) -> Tensor:
        """Whether each learner has refitted at least once, ``(N,)`` bool (before that beta is zero)."""
        return self.counters[:, 3] > 0

    @property
    def num_refits(self) -> Tensor:
        return self.counters[:, 3].clone()

    def replay_size(self, i: int) -> int:
        return min(int(self.counters[i, 0]), self.capacity)

    def _features(self, i: int, x: Tensor) -> Tensor:
        h = self.net.hidden
        return hidden_features(x, h.weight[i].detach(), h.bias[i].detach(), h.activation).to(torch.float64)

    def _update(self, obs, nxt, a, r, term, active) -> TensorDict:
        """Store one transition per learner (``obs (N, d)``), or ``B`` in order (``obs (N, B, d)``, the
        :class:`~torchrl_rnql.robust.FittedQUpdater` view); then refit the learners due."""
        rows = obs.ndim == 3
        if not rows:
            obs, nxt, a, r, term = obs.unsqueeze(1), nxt.unsqueeze(1), a.unsqueeze(1), r.unsqueeze(1), term.unsqueeze(1)
        N, B = obs.shape[:2]
        H, Q, Qn = self._forward_rows(obs, nxt)
        q, delta = self._td(Q, Qn, a, r, term)
        learners = torch.arange(N, device=obs.device) if active is None else active.nonzero().flatten()
        refit = torch.zeros(N, dtype=torch.bool)
        if learners.numel():
            stored = self.counters[learners, 0]
            keep = min(B, self.capacity)  # of more rows than the ring holds, only the newest stay
            pos = stored.unsqueeze(1) + torch.arange(B - keep, B, device=stored.device)  # (n, keep): all-time index
            slots, ring = pos % self.capacity, learners.unsqueeze(1)
            due = refit_due(self.counters[learners, 2] + B, (stored + B).clamp_max(self.capacity), self.refit_every,
                            self.refit_fraction)
            rls = self.rls_between & self.initialized[learners]
            # a step that refits is applied whole or not at all (a refit can fail on a non-finite beta; the
            # other writes of a step cannot fail, so a step without a refit needs no snapshot)
            # the row each kept one overwrites (its all-time index; < 0: none), which left the Gram matrices
            # if it had joined them
            occ = stored.unsqueeze(1) - self.capacity + (pos - stored.unsqueeze(1)) % self.capacity
            touched = learners[due | rls | (occ >= 0).any(1)].tolist()
            undo = self._snapshot(touched, ring, slots) if bool(due.any()) else None
            try:
                old = (occ >= 0) & (occ < self.counters[learners, 1].unsqueeze(1))
                for k, j in old.nonzero().tolist():
                    i, slot = int(learners[k]), int(slots[k, j])
                    h = self._features(i, self.obs[i, slot])
                    self.gram[i, int(self.action[i, slot])].sub_(torch.outer(h, h))
                self.obs[ring, slots] = obs[learners, B - keep:].to(torch.float64)
                self.next_obs[ring, slots] = nxt[learners, B - keep:].to(torch.float64)
                self.reward[ring, slots], self.action[ring, slots] = r[learners, B - keep:], a[learners, B - keep:]
                self.terminated[ring, slots] = term[learners, B - keep:]
                self.counters[learners, 0] += B
                self.counters[learners, 2] += B
                for i in learners[rls].tolist():
                    self._rls(i, H[i], a[i], q[i] + delta[i])
                for i in learners[due].tolist():
                    self._refit(i)
                    refit[i] = True
            except Exception:
                if undo is not None:
                    undo()
                raise
        if not rows:
            delta, q = delta.squeeze(1), q.squeeze(1)
        return TensorDict(td_error=delta, q_value=q, initialized=self.initialized.clone(), refit=refit,
                          batch_size=[N])

    def _forward_rows(self, obs: Tensor, nxt: Tensor):
        """``(H, Q, Q')`` of ``(N, B, d)`` rows: features of ``s``, Q-values of ``s`` and ``s'``, ``(N, B, .)``."""
        if obs.shape[1] == 1:  # one transition per learner: the shared one-pass path (and its feature memo)
            H, Q, Qn = self._forward_both(obs[:, 0], nxt[:, 0])
            return H.unsqueeze(1), Q.unsqueeze(1), Qn.unsqueeze(1)
        net, B = self.net, obs.shape[1]
        H2 = batched_hidden_features(torch.cat([obs, nxt], 1), net.hidden.weight.detach(), net.hidden.bias.detach(),
                                     net.hidden.activation)
        Q2 = batched_q_values(H2, net.beta.detach()).to(torch.float64)
        return H2[:, :B], Q2[:, :B], Q2[:, B:]

    def _rls(self, i: int, H: Tensor, act: Tensor, y: Tensor) -> None:
        """``rls_between``: learner ``i``'s recursive least-squares steps on the taken actions' columns of
        beta from ``P_a = (G_a + lambda I)^-1`` (the covariance of its last refit), one row after another
        with the targets ``y`` the step computed before it changed anything (float64; P kept symmetric)."""
        beta = self.net.beta.data[i]
        for h, a, t in zip(H.to(torch.float64), act.tolist(), y):
            P = self.P[i, a]
            Ph = P @ h
            k = Ph / (1.0 + h @ Ph)
            col = beta[:, a].to(torch.float64)
            beta[:, a] = (col + k * (t - h @ col)).to(beta.dtype)
            P -= torch.outer(k, Ph)
            self.P[i, a] = 0.5 * (P + P.T)

    def _snapshot(self, touched, ring, slots):
        """What a step may change for learners ``touched`` (Gram, beta, P) and at the rows ``ring, slots``
        of the replay (and the counters), and a function that puts it back."""
        grams = {i: self.gram[i].clone() for i in touched}
        beta, counters = self.net.beta.data[touched].clone(), self.counters.clone()
        weight, scale = self.net.hidden.weight.data[touched].clone(), self.input_scale[touched].clone()
        P = self.P[touched].clone() if self.rls_between else None
        rows = [(t, t[ring, slots].clone()) for t in (self.obs, self.next_obs, self.reward, self.action,
                                                       self.terminated)]

        def undo() -> None:
            for i, g in grams.items():
                self.gram[i].copy_(g)
            self.net.beta.data[touched] = beta
            self.net.hidden.weight.data[touched], self.input_scale[touched] = weight, scale
            if P is not None:
                self.P[touched] = P
            self.counters.copy_(counters)
            for t, old in rows:
                t[ring, slots] = old
        return undo

    def _flush(self, i: int) -> None:
        """Add the rows stored since the last refit to learner ``i``'s Gram matrices."""
        stored, in_gram = int(self.counters[i, 0]), int(self.counters[i, 1])
        first = max(in_gram, stored - self.capacity)  # rows overwritten before they joined never join
        slots = torch.arange(first, stored, device=self.gram.device) % self.capacity
        H, act = self._features(i, self.obs[i, slots]), self.action[i, slots]
        for a in act.unique().tolist():
            rows = H[act == a]
            self.gram[i, a].addmm_(rows.T, rows)
        self.counters[i, 1] = stored

    def _scale_from_replay(self, i: int) -> None:
        """``input_scale="auto"``: learner ``i``'s entries that no space bound scales (NaN in
        ``input_scale``) are divided by their largest ``|x|`` over its replay (observations and next
        observations: its first frames), once, at its first refit, before any of its features is built
        (beta is zero until then, so nothing it did depended on them)."""
        pending = torch.isnan(self.input_scale[i])
        if not bool(pending.any()):
            return
        size = self.replay_size(i)
        seen = torch.maximum(self.obs[i, :size].abs().amax(0), self.next_obs[i, :size].abs().amax(0))[pending]
        scale = torch.where(seen > 0, seen, torch.ones_like(seen))
        w = self.net.hidden.weight.data[i]  # (L, in), a view
        w[:, pending] = w[:, pending] / scale.to(w.dtype)
        self.input_scale[i, pending] = scale

    def _refit(self, i: int) -> None:
        """Learner ``i``'s fitted-Q sweeps over its replay; beta is written only when all is finite."""
        self._scale_from_replay(i)
        self._flush(i)
        size = self.replay_size(i)
        obs, nxt = self.obs[i, :size], self.next_obs[i, :size]
        H = self._features(i, obs)
        Hn = next_features(H, obs, nxt, lambda x: self._features(i, x))
        cont = self.gamma * (~self.terminated[i, :size]).to(torch.float64)
        beta, chol = fitted_q_sweeps(H, Hn, self.action[i, :size], self.reward[i, :size], cont, self.gram[i],
                                  self.ridge, self.net.beta[i].detach().to(torch.float64), self.sweeps,
                                  ridge_per_row=self.ridge_per_row, polyak=self.polyak)
        if not bool(torch.isfinite(beta).all()):
            from torchrl_rnql.errors import DivergenceError

            raise DivergenceError(f"BatchedFittedQUpdater: learner {i}'s refit produced a non-finite beta; "
                                  "its beta was left as it was.", learners=[i])
        self.net.beta.data[i] = beta.to(self.net.beta.dtype)
        if self.rls_between:
            self.P[i] = torch.cholesky_inverse(chol)
        self.counters[i, 2] = 0
        self.counters[i, 3] += 1

    def refit(self, learners: Optional[Sequence[int]] = None) -> None:
        """Refit now (``learners``, default all with a non-empty replay), over their replays as they are."""
        for i in range(self.net.num_learners) if learners is None else learners:
            if self.replay_size(i):
                with torch.no_grad():
                    self._refit(int(i))

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # a checkpoint's replay and Gram matrices must be what the refits compute with: same shape, finite
        for name in ("obs", "next_obs", "reward", "gram", "P"):  # (input_scale is NaN where still to be read)
            check_state_tensor(state_dict, prefix + name, getattr(self, name).shape)
        super()._load_from_state_dict(state_dict, prefix, *args)

    def extra_repr(self) -> str:
        return (f"ridge={self.ridge}, ridge_per_row={self.ridge_per_row}, polyak={self.polyak}, "
                f"refit_every={self.refit_every}, refit_fraction={self.refit_fraction}, sweeps={self.sweeps}, "
                f"capacity={self.capacity}, rls_between={self.rls_between}")


def make_batched_robust_learner(observation_size: int, num_actions: int, seeds: Sequence[int], *,
                                preset: RobustPreset = ROBUST, in_key: str = "observation", device=None,
                                observation_bounds=None, **options) -> tuple[BatchedLearner, BatchedEGreedy]:
    """``N = len(seeds)`` learners of the robust preset and their epsilon-greedy exploration.

    ``options`` override fields of ``preset`` (as ``make_learner``'s ``preset_options``; an unknown
    name raises :class:`ValueError`). The net is a :class:`BatchedOSELMQNet` whose hidden weights
    are divided by ``input_scale`` (as :class:`~torchrl_rnql.robust.ScaledOSELMQNet` folds it), so
    ``net.learner(i)`` computes learner ``i``'s features from raw observations. ``input_scale="auto"``
    takes the scale of each entry from ``observation_bounds`` (``(low, high)``, e.g. the gymnasium
    space's; :func:`bounds_scale`) where they bound it, and from each learner's first frames otherwise
    (:class:`BatchedFittedQUpdater`); the updater's ``input_scale`` buffer holds what was folded.

    Examples:
        >>> from torchrl_rnql.batched_robust import make_batched_robust_learner
        >>> learner, explore = make_batched_robust_learner(4, 2, seeds=[0, 1], input_scale=(2.4, 3, 0.21, 3))
        >>> type(learner.updater).__name__, learner.net.num_hidden, explore.eps_frames
        ('BatchedFittedQUpdater', 512, 10000)
    """
    p = preset_with(options, preset)
    auto = isinstance(p.input_scale, str)
    if auto and p.input_scale != "auto":
        raise ValueError(f"input_scale: numbers, None or 'auto', got {p.input_scale!r}")
    scale = input_scale_tensor(None if auto else p.input_scale, observation_size, p.activation)
    if auto:
        scale = torch.full((observation_size,), float("nan"), dtype=torch.float64) if observation_bounds is None \
            else bounds_scale(*observation_bounds)
        if scale.shape != (observation_size,):
            raise ValueError(f"observation_bounds: {observation_size} entries expected, got {tuple(scale.shape)}")
    net = BatchedOSELMQNet(observation_size, num_actions, p.num_hidden, seeds, activation=p.activation,
                           hidden_scale=p.hidden_scale, device=device)
    if p.input_scale is not None:
        with torch.no_grad():
            net.hidden.weight.div_(torch.nan_to_num(scale, nan=1.0).to(net.hidden.weight))
    updater = BatchedFittedQUpdater(net, gamma=p.gamma, ridge=p.ridge, refit_every=p.refit_every,
                                    refit_fraction=p.refit_fraction, sweeps=p.sweeps, capacity=p.capacity,
                                    ridge_per_row=p.ridge_per_row, polyak=p.polyak, rls_between=p.rls_between,
                                    observation_key=in_key)
    updater.input_scale.copy_(scale.to(updater.input_scale).expand_as(updater.input_scale))
    explore = BatchedEGreedy(seeds, eps_init=p.eps_init, eps_end=p.eps_end, eps_frames=p.eps_frames, device=device)
    actor = TensorDictModule(net, in_keys=[in_key], out_keys=["action_value"])
    return BatchedLearner(algo="rnql-robust", net=net, actor=actor, updater=updater), explore

