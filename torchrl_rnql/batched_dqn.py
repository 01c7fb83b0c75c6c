"""N independent TorchRL-style DQN learners in one pipeline: stacked MLPs, replay, target networks, Adam.

The DQN beside RNQL and BPQL in :mod:`torchrl_rnql.batched` (docs/batched.md, "Batched DQN").
Learner ``i`` is what TorchRL's single DQN computes: ``DQNLoss(delay_value=True)`` (TD(0), ``"l2"``
loss, mean over the minibatch) on a ``torchrl.modules.MLP``, ``torch.optim.Adam``,
``clip_grad_norm_`` and a ``HardUpdate`` of the target network, fed from its own replay buffer.
:class:`BatchedMLPQNet` holds the ``N`` networks as stacked parameters and evaluates them with
batched matrix products (``baddbmm``), which measured faster than ``torch.func.vmap`` over
``functional_call`` (docs/batched.md); :class:`BatchedDQNUpdater` holds the replay buffers, the
target networks, the per-learner Adam state and the replay-sampling generators.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl.modules import MLP

from torchrl_rnql.batched_common import check_transitions, read_transitions, replay_seed

__all__ = ["BatchedDQNUpdater", "BatchedMLPQNet", "mlp_q_values", "seeded_mlp"]


def seeded_mlp(in_features: int, num_actions: int, num_cells: Sequence[int], seed: int) -> MLP:
    """The seeding convention of a DQN learner: ``torch.manual_seed(seed)``, then
    ``MLP(in_features=..., out_features=num_actions, num_cells=list(num_cells))`` on the CPU.

    The global RNG is restored afterwards (``torch.random.fork_rng``), so building a learner does
    not shift anyone else's random numbers.

    Examples:
        >>> import torch
        >>> from torchrl.modules import MLP
        >>> from torchrl_rnql.batched_dqn import seeded_mlp
        >>> _ = torch.manual_seed(7)
        >>> reference = MLP(in_features=5, out_features=3, num_cells=[8, 8])
        >>> all(torch.equal(a, b) for a, b in zip(seeded_mlp(5, 3, (8, 8), 7).parameters(), reference.parameters()))
        True
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return MLP(in_features=int(in_features), out_features=int(num_actions), num_cells=[int(c) for c in num_cells])


def mlp_q_values(params: Sequence[Tensor], x: Tensor) -> Tensor:
    """The stacked MLPs on ``x (N, B, in)``: ``params`` is ``[W0 (N, out, in), b0 (N, out), W1, b1, ...]``,
    tanh between the layers (``MLP``'s default); returns ``(N, B, A)``."""
    last = len(params) // 2 - 1
    for j in range(last + 1):
        x = torch.baddbmm(params[2 * j + 1].unsqueeze(1), x, params[2 * j].mT)
        if j < last:
            x = torch.tanh(x)
    return x


class BatchedMLPQNet(nn.Module):
    """``N`` MLP Q-networks (``torchrl.modules.MLP``, tanh hidden layers), one per seed, stacked.

    Learner ``i`` starts with the weights of :func:`seeded_mlp` ``(..., seeds[i])`` exactly. The
    parameters are ``params = [W0 (N, c0, in), b0 (N, c0), ..., W_last (N, A, c_last), b_last (N, A)]``
    (float32, as ``MLP``); :meth:`forward` maps ``(N, obs)`` or ``(N, B, obs)`` to ``(N, A)`` or
    ``(N, B, A)``.

    Args:
        in_features, num_actions: observation size and number of actions.
        seeds: one seed per learner.

    Keyword Args:
        num_cells: the hidden layers' widths (``make_learner``'s ``dqn_cells``).
        device: where the parameters live (built on the CPU, then moved).

    Examples:
        >>> import torch
        >>> from torchrl_rnql.batched_dqn import BatchedMLPQNet
        >>> net = BatchedMLPQNet(5, 3, [0, 1], num_cells=(16, 16))
        >>> net(torch.zeros(2, 5)).shape
        torch.Size([2, 3])
        >>> mlp = net.learner(1)  # a torchrl.modules.MLP; its own forward rounds a little differently
        >>> type(mlp).__name__, torch.allclose(mlp(torch.zeros(5)), net(torch.zeros(2, 5))[1], rtol=0, atol=1e-6)
        ('MLP', True)
    """

    def __init__(self, in_features: int, num_actions: int, seeds: Sequence[int], *,
                 num_cells: Sequence[int] = (128, 128), device=None) -> None:
        super().__init__()
        seeds, cells = [int(s) for s in seeds], [int(c) for c in num_cells]
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError(f"need at least one seed and distinct seeds, got {seeds}")
        if int(in_features) < 1 or int(num_actions) < 1 or not cells or min(cells) < 1:
            raise ValueError(f"need in_features, num_actions and every width of num_cells >= 1 (at least one "
                             f"hidden layer), got {in_features}, {num_actions}, {list(num_cells)}")
        self.in_features, self.num_actions, self.num_cells = int(in_features), int(num_actions), cells
        self.num_learners, self.seeds = len(seeds), seeds
        mlps = [seeded_mlp(in_features, num_actions, cells, s) for s in seeds]
        stacked = [torch.stack([p.detach() for p in ps]) for ps in zip(*(m.parameters() for m in mlps))]
        self.params = nn.ParameterList([nn.Parameter(p.to(device)) for p in stacked])

    def forward(self, observation: Tensor) -> Tensor:
        x = observation
        if x.ndim not in (2, 3) or x.shape[0] != self.num_learners or x.shape[-1] != self.in_features:
            raise ValueError(f"observation must be ({self.num_learners}, [B,] {self.in_features}), got {tuple(x.shape)}")
        x = x.to(self.params[0].dtype)
        q = mlp_q_values(list(self.params), x if x.ndim == 3 else x.unsqueeze(1))
        return q if x.ndim == 3 else q.squeeze(1)

    @torch.no_grad()
    def learner(self, i: int) -> MLP:
        """Learner ``i`` as a stand-alone ``torchrl.modules.MLP`` (a copy: greedy checks, checkpoints)."""
        mlp = seeded_mlp(self.in_features, self.num_actions, self.num_cells, self.seeds[i]).to(self.params[0].device)
        for mine, theirs in zip(self.params, mlp.parameters()):
            theirs.copy_(mine[i])
        return mlp


class BatchedDQNUpdater(nn.Module):
    """DQN for ``N`` learners: replay, a hard-updated target network, Adam and gradient-norm clipping.

    Per learner, each :meth:`step` (one transition per learner) stores the transition in the
    learner's ring buffer (``replay_size`` transitions, tensors ``(N, replay_size, ...)``); once it
    holds ``batch_size`` transitions, every step samples ``batch_size`` indices uniformly with
    replacement, ``torch.randint(stored, (batch_size,), generator=g_i)``, from the learner's own CPU
    generator (seeded with :func:`~torchrl_rnql.batched_common.replay_seed` of its seed, so its
    stream does not depend on ``N``), and takes one gradient step on TorchRL's default
    ``DQNLoss``: ``mean_b (Q(s_b, a_b) - y_b)^2`` with ``y = r + gamma (1 - terminated) max_a'
    Q_target(s', a')`` (``gamma`` a float32 tensor, as TorchRL's TD(0) estimator holds it). The
    gradient is clipped to ``max_grad_norm`` (``clip_grad_norm_``'s rule, per learner), then Adam
    steps with the learner's own step count; after every ``target_update``-th gradient step the
    target network is copied from the online one (``HardUpdate``). An inactive learner stores
    nothing, samples nothing and keeps its weights, target, Adam state and counters bit for bit.

    Args:
        net (BatchedMLPQNet): the learners' online networks.

    Keyword Args:
        gamma, lr: discount and Adam learning rate.
        replay_size, batch_size, target_update: buffer capacity, minibatch size, gradient steps
            between target copies.
        max_grad_norm: clip threshold (``None``: no clipping); betas, eps: Adam's.
        observation_key: the observation entry of a batch.

    :meth:`step` returns ``td_error`` and ``q_value`` of the absorbed transition (pre-step weights,
    target network), ``loss`` (the minibatch loss; NaN for a learner that took no gradient step)
    and ``initialized`` (learning has started), each of batch ``[N]``.
    """

    def __init__(self, net: BatchedMLPQNet, *, gamma: float = 0.9, lr: float = 1e-3, replay_size: int = 10_000,
                 batch_size: int = 32, target_update: int = 500, max_grad_norm: Optional[float] = 10.0,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8,
                 observation_key: NestedKey = "observation") -> None:
        super().__init__()
        if not isinstance(net, BatchedMLPQNet):
            raise TypeError(f"expected a BatchedMLPQNet, got {type(net).__name__}")
        if not 0 <= gamma <= 1 or not lr > 0 or (max_grad_norm is not None and not max_grad_norm > 0):
            raise ValueError(f"need gamma in [0, 1], lr > 0 and max_grad_norm > 0 or None, got {gamma}, {lr}, {max_grad_norm}")
        if not 1 <= int(batch_size) <= int(replay_size) or int(target_update) < 1:
            raise ValueError(f"need 1 <= batch_size <= replay_size and target_update >= 1, got batch_size={batch_size}, "
                             f"replay_size={replay_size}, target_update={target_update}")
        if not (0 <= betas[0] < 1 and 0 <= betas[1] < 1 and eps > 0):
            raise ValueError(f"Adam needs betas in [0, 1) and eps > 0, got {betas}, {eps}")
        object.__setattr__(self, "net", net)  # referenced, not registered: the net checkpoints itself
        self.gamma, self.lr, self.observation_key = float(gamma), float(lr), observation_key
        self.replay_size, self.batch_size, self.target_update = int(replay_size), int(batch_size), int(target_update)
        self.max_grad_norm, self.betas, self.eps = max_grad_norm, (float(betas[0]), float(betas[1])), float(eps)
        N, d, C, p0 = net.num_learners, net.in_features, self.replay_size, net.params[0]
        dev, dt = p0.device, p0.dtype
        self.register_buffer("gamma_tensor", torch.tensor(self.gamma, device=dev))  # float32, as TD0Estimator's
        for name, shape, dtype in (("replay_observation", (N, C, d), dt), ("replay_next_observation", (N, C, d), dt),
                                   ("replay_action", (N, C), torch.int64), ("replay_reward", (N, C), dt),
                                   ("replay_terminated", (N, C), torch.bool), ("replay_cursor", (N,), torch.int64),
                                   ("replay_count", (N,), torch.int64), ("grad_steps", (N,), torch.int64)):
            self.register_buffer(name, torch.zeros(shape, dtype=dtype, device=dev))
        for j, p in enumerate(net.params):
            self.register_buffer(f"target_{j}", p.detach().clone())
            self.register_buffer(f"exp_avg_{j}", torch.zeros_like(p.detach()))
            self.register_buffer(f"exp_avg_sq_{j}", torch.zeros_like(p.detach()))
        self.generators = [torch.Generator().manual_seed(replay_seed(s)) for s in net.seeds]

    def _stacked(self, prefix: str) -> list[Tensor]:
        return [getattr(self, f"{prefix}_{j}") for j in range(len(self.net.params))]

    @property
    def initialized(self) -> Tensor:
        """Whether each learner has started learning (its buffer holds ``batch_size`` transitions), ``(N,)``."""
        return self.replay_count >= self.batch_size

    def get_extra_state(self) -> dict:
        return {"generators": [g.get_state() for g in self.generators]}

    def set_extra_state(self, state: dict) -> None:
        if len(state["generators"]) != self.net.num_learners:
            raise ValueError(f"checkpoint has {len(state['generators'])} generators, this updater {self.net.num_learners}")
        for g, s in zip(self.generators, state["generators"]):
            g.set_state(s)

    def step(self, batch: TensorDictBase, active: Optional[Tensor] = None) -> TensorDict:
        """Absorb one transition per learner from ``batch`` (batch size ``(N,)``); return the metrics.

        Reads what the other batched updaters read (``observation``, ``action``, ``("next",
        "reward")``, ``("next", "terminated")``, ``("next", "observation")``); a terminated
        transition does not bootstrap, a truncated one does.
        """
        return self.update(*read_transitions(batch, self.observation_key, self.net.num_actions), active)

    def update(self, observation: Tensor, action: Tensor, reward: Tensor, next_observation: Tensor,
               terminated: Tensor, active: Optional[Tensor] = None) -> TensorDict:
        """:meth:`step` on tensors: one transition per learner, ``(N, obs)``, ``(N,)`` (or ``(N, 1)``)."""
        net = self.net
        obs, nxt, a, r, term, active = check_transitions(net.num_learners, net.in_features, net.num_actions,
                                                         net.params[0].device, observation, action, reward,
                                                         next_observation, terminated, active)
        with torch.no_grad():
            return self._update(obs, nxt, a, r, term, active)

    def _update(self, obs, nxt, a, r, term, active) -> TensorDict:
        N, dt = self.net.num_learners, self.net.params[0].dtype
        obs, nxt, r = obs.to(dt), nxt.to(dt), r.to(dt)
        q = mlp_q_values([p.detach() for p in self.net.params], obs.unsqueeze(1)).squeeze(1)
        q = q.gather(-1, a.unsqueeze(-1)).squeeze(-1)
        next_q = mlp_q_values(self._stacked("target"), nxt.unsqueeze(1)).amax(-1).squeeze(1)
        y = r + self.gamma_tensor * (~term).int() * next_q
        who = torch.arange(N, device=obs.device) if active is None else active.nonzero().flatten()
        if who.numel():
            c = self.replay_cursor[who]
            for buf, value in ((self.replay_observation, obs), (self.replay_next_observation, nxt),
                               (self.replay_action, a), (self.replay_reward, r), (self.replay_terminated, term)):
                buf[who, c] = value[who]
            self.replay_cursor[who] = (c + 1) % self.replay_size
            self.replay_count[who] = (self.replay_count[who] + 1).clamp_max(self.replay_size)
        learning = self.initialized if active is None else self.initialized & active
        loss = torch.full((N,), math.nan, dtype=torch.float64, device=obs.device)
        if bool(learning.any()):
            who = learning.nonzero().flatten()
            loss[who] = self._learn(who, full=who.numel() == N).to(torch.float64)
        return TensorDict(td_error=(y - q).to(torch.float64), q_value=q.to(torch.float64), loss=loss,
                          initialized=self.initialized.clone(), batch_size=[N])

    def gradients(self, params: list[Tensor], targets: list[Tensor], obs: Tensor, action: Tensor, reward: Tensor,
                  next_obs: Tensor, terminated: Tensor) -> tuple[Tensor, list[Tensor]]:
        """DQNLoss's default loss per learner on minibatches ``(k, B, ...)`` and its gradients.

        ``mean_b (Q(s, a) - y)^2``, ``y = r + gamma (1 - terminated) max_a' Q_target(s', a')``;
        returns ``(loss (k,), [dloss/dparam (k, ...)])``: autograd through the batched products
        (the sum of the learners' losses, whose gradient in learner ``i``'s weights is its own).
        """
        next_q = mlp_q_values(targets, next_obs).amax(-1)
        target = reward + self.gamma_tensor * (~terminated).int() * next_q
        params = [p.clone().requires_grad_() for p in params]
        with torch.enable_grad():
            pred = mlp_q_values(params, obs).gather(-1, action.unsqueeze(-1)).squeeze(-1)
            loss = torch.nn.functional.mse_loss(pred, target, reduction="none").mean(-1)
            grads = torch.autograd.grad(loss.sum(), params)
        return loss.detach(), list(grads)

    def _learn(self, who: Tensor, full: bool) -> Tensor:
        """One gradient step, clip and Adam step for learners ``who``; returns their minibatch losses."""
        B, dev = self.batch_size, who.device
        ids = who.tolist()
        sizes = self.replay_count[who].tolist()
        idx = torch.stack([torch.randint(int(s), (B,), generator=self.generators[i]) for i, s in zip(ids, sizes)]).to(dev)
        rows = who.unsqueeze(1)
        o, o2 = self.replay_observation[rows, idx], self.replay_next_observation[rows, idx]
        act, rew, ter = self.replay_action[rows, idx], self.replay_reward[rows, idx], self.replay_terminated[rows, idx]

        def take(t: Tensor) -> Tensor:  # every learner: the tensor itself; some: a copy of their rows
            return t if full else t[who]

        def put(t: Tensor, value: Tensor) -> None:  # write back what take() copied and was updated in place
            if not full:
                t[who] = value

        params = [take(p.detach()) for p in self.net.params]
        loss, grads = self.gradients(params, [take(t) for t in self._stacked("target")], o, act, rew, o2, ter)
        k = len(ids)

        def per(v: Tensor, g: Tensor) -> Tensor:  # a (k,) value broadcast over a (k, ...) tensor
            return v.view(k, *[1] * (g.ndim - 1))

        if self.max_grad_norm is not None:  # torch.nn.utils.clip_grad_norm_, per learner
            total = torch.stack([torch.linalg.vector_norm(g.flatten(1), 2, dim=1) for g in grads], 1)
            total = torch.linalg.vector_norm(total, 2, dim=1)
            coef = (self.max_grad_norm / (total + 1e-6)).clamp(max=1.0)
            grads = [g * per(coef, g) for g in grads]
        steps = take(self.grad_steps) + 1
        (b1, b2), dt = self.betas, params[0].dtype
        counts = steps.tolist()  # torch.optim.Adam's bias corrections, in double on the host as Adam does
        neg_step = torch.tensor([-(self.lr / (1 - b1 ** t)) for t in counts], dtype=dt, device=dev)
        bc2_sqrt = torch.tensor([(1 - b2 ** t) ** 0.5 for t in counts], dtype=dt, device=dev)
        for p, g, m_buf, v_buf in zip(self.net.params, grads, self._stacked("exp_avg"), self._stacked("exp_avg_sq")):
            m = take(m_buf).lerp_(g, 1 - b1)
            v = take(v_buf).mul_(b2).addcmul_(g, g, value=1 - b2)
            denom = (v.sqrt() / per(bc2_sqrt, v)).add_(self.eps)
            put(m_buf, m)
            put(v_buf, v)
            put(p.data, take(p.data).add_(per(neg_step, m) * m / denom))
        if full:
            self.grad_steps.copy_(steps)
        else:
            self.grad_steps[who] = steps
        due = (steps % self.target_update == 0)
        if bool(due.any()):
            learners = who[due]
            for p, t in zip(self.net.params, self._stacked("target")):
                t[learners] = p.data[learners]
        return loss
