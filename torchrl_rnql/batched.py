"""N independent learners in one pipeline: a learner dimension for RNQL, BPQL and DQN (docs/batched.md).

Every tensor has a leading learner dimension ``N``: observations ``(N, obs)``, Q-values ``(N, A)``,
actions ``(N,)``. Learner ``i`` has its own seed (hidden layer, exploration generator; the caller
seeds its environment) and computes exactly, bit for bit, what the same code computes with ``N = 1``
and that seed alone (the reference semantics). :class:`BatchedOSELMQNet` (eq. 10-12),
:class:`BatchedBoltzmann` (eq. 19-20), :class:`BatchedRNQLUpdater` (eq. 13-16) and
:class:`BatchedBPQLUpdater` (the paper's SGD baseline); :func:`make_batched_learner` builds them, and
the DQN of :mod:`torchrl_rnql.batched_dqn` (which keeps the single run's semantics within rounding).
Every ``step`` takes an optional ``active`` mask ``(N,)``: an inactive (frozen, converged)
learner's state stays unchanged bit for bit.
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn


from torchrl_rnql.batched_common import check_learners_finite, check_transitions, exploration_seed, read_transitions
from torchrl_rnql.batched_dqn import BatchedDQNUpdater, BatchedMLPQNet
from torchrl_rnql.defaults import LEARNERS, learner_defaults
from torchrl_rnql.exploration import BatchedBoltzmann
from torchrl_rnql.modules import OSELMQNet
from torchrl_rnql.oselm.batched import (BatchedRandomHiddenLayer, BatchedRLS, batched_hidden_features,
                                        batched_q_values)

_RNQL, _BPQL, _DQN = LEARNERS["rnql"], LEARNERS["bpql"], LEARNERS["dqn"]
__all__ = ["BatchedBPQLUpdater", "BatchedBoltzmann", "BatchedDQNUpdater", "BatchedLearner", "BatchedMLPQNet",
           "BatchedOSELMQNet", "BatchedRNQLUpdater", "exploration_seed", "make_batched_learner"]


class BatchedOSELMQNet(nn.Module):
    """``N`` single-hidden-layer Q-networks ``Q_i(s) = h_i(s) beta_i`` (eq. 10-12), one per seed.

    Learner ``i``'s hidden layer is that of ``OSELMQNet(..., seed=seeds[i])`` bit for bit
    (:class:`~torchrl_rnql.oselm.batched.BatchedRandomHiddenLayer`); ``beta (N, L, A)`` is a
    parameter starting at zero. :meth:`forward` maps ``(N, obs)`` or ``(N, B, obs)`` observations to
    Q-values ``(N, A)`` or ``(N, B, A)`` in the input's floating dtype, as :class:`OSELMQNet` does.

    Args:
        in_features, num_actions, num_hidden: as for :class:`OSELMQNet`.
        seeds: one hidden-layer seed per learner.

    Keyword Args:
        activation, trainable_hidden, hidden_scale, dtype, device: as for :class:`OSELMQNet`.

    Examples:
        >>> import torch
        >>> from torchrl_rnql.batched import BatchedOSELMQNet
        >>> net = BatchedOSELMQNet(5, 3, 16, seeds=[0, 1])
        >>> net(torch.zeros(2, 5)).shape
        torch.Size([2, 3])
        >>> bool((net.learner(1).hidden.weight == net.hidden.weight[1]).all())
        True
    """

    def __init__(self, in_features: int, num_actions: int, num_hidden: int, seeds: Sequence[int], *,
                 activation: str = "sigmoid", trainable_hidden: bool = False, hidden_scale: float = 1.0,
                 dtype: torch.dtype = torch.float64, device=None) -> None:
        super().__init__()
        if int(num_actions) < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}.")
        self.hidden = BatchedRandomHiddenLayer(in_features, num_hidden, seeds, activation=activation,
                                               scale=hidden_scale, trainable=trainable_hidden,
                                               dtype=dtype, device=device)
        self.in_features, self.num_actions, self.num_hidden = int(in_features), int(num_actions), int(num_hidden)
        self.num_learners, self.seeds = self.hidden.num_learners, self.hidden.seeds
        self.trainable_hidden = bool(trainable_hidden)
        self.beta = nn.Parameter(torch.zeros(self.num_learners, num_hidden, num_actions, dtype=dtype, device=device))
        self._memo = None  # (observation, its key, h(observation)): see remember_features

    def _memo_key(self, observation: Tensor) -> tuple:
        h = self.hidden
        return observation._version, h.weight._version, h.bias._version

    def remember_features(self, observation: Tensor, H: Tensor) -> None:
        """Keep ``H = h(observation)`` for the next :meth:`features` call, if that call gets this very tensor.

        The batched RNQL updater computes ``h(s')`` of each transition; the policy's next call gets
        the same tensor as its ``s`` (``step_mdp`` moves it, unless a copy was reset), so the hidden
        layer runs once per transition, not twice. The memo is used at most once, and only while
        the tensor and the hidden weights are unchanged (their version counters), so the features
        are those ``self.hidden`` computes, bit for bit. A trainable hidden layer (BPQL) keeps none.
        """
        if not self.trainable_hidden:
            self._memo = (observation, self._memo_key(observation), H)

    def features(self, observation: Tensor) -> Tensor:
        """``H = h(s)`` per learner, ``(N, [B,] L)``, in the network's dtype (eq. 10-11)."""
        memo, self._memo = self._memo, None
        if memo is not None and memo[0] is observation and memo[1] == self._memo_key(observation):
            return memo[2]
        return self.hidden(observation)

    def forward(self, observation: Tensor) -> Tensor:
        q = batched_q_values(self.features(observation), self.beta)
        return q.to(observation.dtype if observation.is_floating_point() else torch.get_default_dtype())

    @torch.no_grad()
    def learner(self, i: int) -> OSELMQNet:
        """Learner ``i`` as a stand-alone :class:`OSELMQNet` (a copy: for greedy checks and checkpoints)."""
        h = self.hidden
        net = OSELMQNet(self.in_features, self.num_actions, self.num_hidden, activation=h.activation,
                        seed=self.seeds[i], trainable_hidden=self.trainable_hidden, hidden_scale=h.scale,
                        dtype=self.beta.dtype, device=self.beta.device)
        for mine, theirs in ((h.weight, net.hidden.weight), (h.bias, net.hidden.bias), (self.beta, net.beta)):
            theirs.copy_(mine[i])
        return net


class _BatchedUpdater(nn.Module):
    """What both updaters share: reading and validating a batch of ``N`` transitions."""

    def __init__(self, net: BatchedOSELMQNet, gamma: float, observation_key: NestedKey) -> None:
        super().__init__()
        if not isinstance(net, BatchedOSELMQNet):
            raise TypeError(f"expected a BatchedOSELMQNet, got {type(net).__name__}")
        if not 0 <= gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}.")
        object.__setattr__(self, "net", net)  # referenced, not registered: the net checkpoints itself
        self.gamma, self.observation_key = float(gamma), observation_key

    def step(self, batch: TensorDictBase, active: Optional[Tensor] = None) -> TensorDict:
        """Absorb one transition per learner from ``batch`` (batch size ``(N,)``); return the metrics.

        Reads ``observation``, ``action`` (indices ``(N,)``/``(N, 1)``, or one-hot ``(N, A)``),
        ``("next", "reward")``, ``("next", "terminated")`` and ``("next", "observation")``; a
        terminated transition does not bootstrap, a truncated one does.
        """
        return self.update(*read_transitions(batch, self.observation_key, self.net.num_actions), active)

    def update(self, observation: Tensor, action: Tensor, reward: Tensor, next_observation: Tensor,
               terminated: Tensor, active: Optional[Tensor] = None) -> TensorDict:
        """:meth:`step` on tensors: one transition per learner, ``(N, obs)``, ``(N,)`` (or ``(N, 1)``)."""
        with torch.no_grad():
            return self._update(*self._check(observation, action, reward, next_observation, terminated, active))

    def _check(self, observation, action, reward, next_observation, terminated, active):
        """The batch as ``(obs, next_obs, action (N,) int64, reward (N,) f64, terminated (N,) bool, active)``."""
        net = self.net
        return check_transitions(net.num_learners, net.in_features, net.num_actions, net.beta.device,
                                 observation, action, reward, next_observation, terminated, active)

    def _forward_both(self, observation: Tensor, next_observation: Tensor):
        """``(H, Q, Q')``: features and Q-values of ``s`` and Q-values of ``s'``, in one pass."""
        net = self.net
        H2 = batched_hidden_features(torch.stack([observation, next_observation], 1),
                                     net.hidden.weight.detach(), net.hidden.bias.detach(), net.hidden.activation)
        Q2 = batched_q_values(H2, net.beta.detach())
        net.remember_features(next_observation, H2[:, 1].contiguous())  # the policy's next s (train_batch)
        return H2[:, 0], Q2[:, 0].to(torch.float64), Q2[:, 1].to(torch.float64)

    def _td(self, Q: Tensor, Q_next: Tensor, action: Tensor, reward: Tensor, terminated: Tensor):
        """``(q, delta)``: ``Q(s, a)`` and the TD error of eq. 14, ``r + gamma (1 - term) max Q(s') - q``."""
        q = Q.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        target = reward + self.gamma * (~terminated).to(torch.float64) * Q_next.max(-1).values
        return q, target - q


class BatchedRNQLUpdater(_BatchedUpdater):
    """The closed-form RNQL update of ``N`` learners (:class:`OSELMUpdater`'s, one row per learner).

    Per learner: while fewer than ``init_samples`` transitions are stored it stores ``H0`` rows
    ``h(s_j)`` and ``T0`` rows with ``T0[j, a_j] = r_j`` (0 elsewhere); the transition that
    completes ``N0`` starts it (LSQI with ``alpha``, eq. 13, or ``init="original"``). Afterwards the
    eq. 14 target ``y = r + gamma (1 - terminated) max_a' Q(s', a')`` is taken from the online
    network, ``delta = y - Q(s, a)``, and the taken action's row target ``Q(s, a) + eta delta`` goes
    to :meth:`BatchedRLS.update_taken`. ``covariance`` is ``"shared"`` or ``"per_action"``;
    ``forgetting < 1`` is the regularised forgetting of
    :class:`~torchrl_rnql.oselm.RecursiveLeastSquares` per learner
    (and per action), with its ``max_trace``. Everything is computed in float64.

    Args:
        net (BatchedOSELMQNet): the learners' network (fixed hidden layers).

    Keyword Args:
        gamma, eta, init, init_samples, alpha, covariance, forgetting, max_trace: as for
            :class:`OSELMUpdater` (``gamma`` is the TD(0) discount its loss's value estimator holds).
        observation_key: the observation entry of a batch.

    :meth:`step` returns ``td_error`` (``r - Q(s, a)`` while storing), ``q_value``, ``initialized``.
    """

    def __init__(self, net: BatchedOSELMQNet, *, gamma: float = _RNQL["gamma"], eta: float = _RNQL["eta"],
                 init: str = _RNQL["init"],
                 init_samples: int = _RNQL["init_samples"], alpha: float = _RNQL["alpha"],
                 covariance: str = _RNQL["covariance"], forgetting: float = _RNQL["forgetting"],
                 max_trace: Optional[float] = _RNQL["max_trace"],
                 observation_key: NestedKey = "observation") -> None:
        super().__init__(net, gamma, observation_key)
        if net.trainable_hidden:
            raise ValueError("RNQL keeps the hidden layer fixed: build the net with trainable_hidden=False")
        if init not in ("lsqi", "original") or (init == "lsqi" and not alpha > 0) or not 0 < eta <= 1:
            raise ValueError(f"need init 'lsqi' (alpha > 0) or 'original' and eta in (0, 1], got {init!r}, {alpha}, {eta}")
        if int(init_samples) < 1:
            raise ValueError(f"init_samples must be >= 1, got {init_samples}.")
        N, L, A, dev = net.num_learners, net.num_hidden, net.num_actions, net.beta.device
        self.rls = BatchedRLS(N, L, A, covariance=covariance, forgetting=forgetting, max_trace=max_trace, device=dev)
        self.covariance = covariance
        self.init, self.init_samples, self.alpha, self.eta = init, int(init_samples), float(alpha), float(eta)
        f64 = dict(dtype=torch.float64, device=dev)
        self.register_buffer("init_features", torch.zeros(N, self.init_samples, L, **f64))
        self.register_buffer("init_targets", torch.zeros(N, self.init_samples, A, **f64))
        self.register_buffer("init_count", torch.zeros(N, dtype=torch.int64, device=dev))

    @property
    def initialized(self) -> Tensor:
        """Whether each learner's initialisation phase is over, ``(N,)`` bool."""
        return self.rls.initialized

    def _update(self, obs, nxt, a, r, term, active) -> TensorDict:
        H, Q, Qn = self._forward_both(obs, nxt)
        q, delta = self._td(Q, Qn, a, r, term)
        # the batch was validated (check_transitions) and H, q come from it: update_taken's own checks
        # would repeat those (about 30 us a step at N = 20), so the checked entry point takes the rows
        N, ready = self.net.num_learners, self.rls.initialized.clone()
        all_ready = bool(ready.all())  # once every learner has started (most steps): no masks to combine
        learning = (None if all_ready else ready) if active is None else (active if all_ready else active & ready)
        count = N if learning is None else int(learning.sum())
        if count:
            idx = None if count == N else learning.nonzero().flatten()
            self.rls.update_taken_checked(self.net.beta, H, a, q + (delta if self.eta == 1.0 else self.eta * delta), idx)
        if not all_ready:
            storing = ~ready if active is None else active & ~ready
            if bool(storing.any()):
                self._store(storing.nonzero().flatten(), H, a, r)
            delta = torch.where(ready, delta, r - q)
        return TensorDict._new_unsafe(dict(td_error=delta, q_value=q, initialized=self.rls.initialized.clone()),
                                      batch_size=torch.Size([N]))

    def _store(self, idx: Tensor, H: Tensor, a: Tensor, r: Tensor) -> None:
        """Phase 1 for learners ``idx``: store a row each; start those whose N0-th row it is."""
        A = self.net.num_actions
        count = self.init_count[idx]
        T = torch.zeros(idx.numel(), A, dtype=torch.float64, device=H.device)
        T.scatter_(-1, a[idx].unsqueeze(-1), r[idx].unsqueeze(-1))
        h = H[idx].to(torch.float64)
        full = count + 1 == self.init_samples
        if bool(full.any()):
            who = idx[full]
            H0, T0 = self.init_features[who].clone(), self.init_targets[who].clone()
            H0[:, -1], T0[:, -1] = h[full], T[full]
            # initialize() raises before it writes anything; the rows are committed only after it
            beta0, _ = self.rls.initialize(H0, T0, self.alpha if self.init == "lsqi" else None, learners=who)
            self.net.beta.data[who] = beta0.to(self.net.beta.dtype)
        self.init_features[idx, count] = h
        self.init_targets[idx, count] = T
        self.init_count[idx] += 1


class BatchedBPQLUpdater(_BatchedUpdater):
    """BPQL for ``N`` learners: :func:`make_bpql`'s step (DQNLoss ``"l2"``, SGD at ``lr / 2``) for each learner.

    The network must have trainable hidden weights (``trainable_hidden=True``). Per learner and
    transition, with the eq. 14 target ``y = r + gamma (1 - terminated) max_a' Q(s', a')`` from the
    online network (no gradient through it) and ``delta = y - Q(s, a)``: autograd takes the
    gradient of ``delta^2`` (DQNLoss's ``"l2"``) in the hidden weights, biases and ``beta`` through
    the batched forward (the sum of the learners' losses, whose gradient in learner ``i``'s weights
    is its own), and ``torch.optim.SGD`` at ``lr / 2`` over the stacked parameters steps them: the
    paper's ``theta <- theta + lr delta dQ(s, a)/dtheta``. An inactive learner's gradient rows are
    zero, so its weights stay unchanged bit for bit.

    Args:
        net (BatchedOSELMQNet): built with ``trainable_hidden=True``.

    Keyword Args:
        gamma, lr, observation_key: the TD(0) discount, the learning rate, the observation entry.
    """

    def __init__(self, net: BatchedOSELMQNet, *, gamma: float = _BPQL["gamma"], lr: float = _BPQL["lr"],
                 observation_key: NestedKey = "observation") -> None:
        super().__init__(net, gamma, observation_key)
        if not net.trainable_hidden or not lr > 0:
            raise ValueError(f"BPQL trains the hidden layer too (build the net with trainable_hidden=True) with lr > 0, got {lr}")
        self.lr = float(lr)
        self.num_steps = 0  # steps taken, for the DivergenceError message
        # SGD is elementwise, so learner i's step is its own; lr / 2 on (y - Q)^2 as make_bpql
        self.optimizer = torch.optim.SGD([net.hidden.weight, net.hidden.bias, net.beta], lr=self.lr / 2)

    def _update(self, obs, nxt, a, r, term, active) -> TensorDict:
        net, hidden, params = self.net, self.net.hidden, self.optimizer.param_groups[0]["params"]

        def q_values(x: Tensor) -> Tensor:  # h(x) alone equals its row of the stacked h([s, s']) bit for bit
            return batched_q_values(batched_hidden_features(x, hidden.weight, hidden.bias, hidden.activation), net.beta)

        Q_next = q_values(nxt).to(torch.float64)  # no graph: update runs without grad
        with torch.enable_grad():  # only Q(s, a) carries a gradient
            q, delta = self._td(q_values(obs).to(torch.float64), Q_next, a, r, term)
            grads = torch.autograd.grad(delta.pow(2).sum(), params)
        active = None if active is None or bool(active.all()) else active
        for p, g in zip(params, grads):  # an inactive learner's rows may hold anything: its gradient is zero
            p.grad = g if active is None else torch.where(active.view(-1, *[1] * (g.ndim - 1)), g, 0.0)
        self.optimizer.step()  # p.grad keeps the step's gradient until the next step replaces it
        self.num_steps += 1
        check_learners_finite(params, self.num_steps, self.lr)
        return TensorDict(td_error=delta.detach(), q_value=q.detach(), batch_size=[net.num_learners])


@dataclasses.dataclass
class BatchedLearner:
    """A batched network, its Q-value module (``observation`` -> ``action_value``) and its updater."""

    algo: str
    net: BatchedOSELMQNet | BatchedMLPQNet
    actor: TensorDictModule
    updater: _BatchedUpdater | BatchedDQNUpdater


def make_batched_learner(algo: str, observation_size: int, num_actions: int, seeds: Sequence[int], *,
                         num_hidden: int = _RNQL["num_hidden"], activation: str = _RNQL["activation"],
                         hidden_scale: float = _RNQL["hidden_scale"], gamma: Optional[float] = None,
                         init: str = _RNQL["init"], init_samples: int = _RNQL["init_samples"],
                         alpha: float = _RNQL["alpha"], eta: float = _RNQL["eta"],
                         covariance: str = _RNQL["covariance"], forgetting: float = _RNQL["forgetting"],
                         max_trace: Optional[float] = _RNQL["max_trace"], lr: Optional[float] = None,
                         dqn_cells: Sequence[int] = _DQN["dqn_cells"], replay_size: int = _DQN["replay_size"],
                         batch_size: int = _DQN["batch_size"], target_update: int = _DQN["target_update"],
                         max_grad_norm: Optional[float] = _DQN["max_grad_norm"],
                         in_key: str = "observation", device=None) -> BatchedLearner:
    """``N = len(seeds)`` learners of ``algo`` (``"rnql"``, ``"bpql"`` or ``"dqn"``), with :func:`make_learner`'s
    defaults (:data:`torchrl_rnql.defaults.LEARNERS`; ``gamma`` and ``lr`` left at ``None`` take ``algo``'s).

    ``"dqn"``: :class:`~torchrl_rnql.batched_dqn.BatchedMLPQNet` of ``dqn_cells`` and
    :class:`~torchrl_rnql.batched_dqn.BatchedDQNUpdater` (replay, target network, Adam at ``lr``,
    clipping at ``max_grad_norm``). ``forgetting`` and ``max_trace`` are RNQL's regularised
    forgetting (:class:`BatchedRLS`). Options that do not apply to ``algo`` are ignored.

    Examples:
        >>> from torchrl_rnql.batched import make_batched_learner
        >>> learner = make_batched_learner("rnql", 5, 5, seeds=[0, 1, 2], num_hidden=20, init_samples=30)
        >>> type(learner.updater).__name__, learner.updater.initialized.tolist()
        ('BatchedRNQLUpdater', [False, False, False])
        >>> type(make_batched_learner("dqn", 5, 5, seeds=[0, 1], lr=1e-3).updater).__name__
        'BatchedDQNUpdater'
    """
    table = learner_defaults(algo)
    gamma = table["gamma"] if gamma is None else gamma
    lr = table.get("lr") if lr is None else lr
    if algo == "dqn":
        net = BatchedMLPQNet(observation_size, num_actions, seeds, num_cells=dqn_cells, device=device)
        updater = BatchedDQNUpdater(net, gamma=gamma, lr=lr, replay_size=replay_size, batch_size=batch_size,
                                    target_update=target_update, max_grad_norm=max_grad_norm, observation_key=in_key)
    else:
        net = BatchedOSELMQNet(observation_size, num_actions, num_hidden, seeds, activation=activation,
                               trainable_hidden=algo == "bpql", hidden_scale=hidden_scale, device=device)
    if algo == "rnql":
        updater = BatchedRNQLUpdater(net, gamma=gamma, eta=eta, init=init, init_samples=init_samples,
                                     alpha=alpha, covariance=covariance, forgetting=forgetting,
                                     max_trace=max_trace, observation_key=in_key)
    elif algo == "bpql":
        updater = BatchedBPQLUpdater(net, gamma=gamma, lr=lr, observation_key=in_key)
    actor = TensorDictModule(net, in_keys=[in_key], out_keys=["action_value"])
    return BatchedLearner(algo=algo, net=net, actor=actor, updater=updater)
