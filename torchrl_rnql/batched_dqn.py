"""N independent TorchRL-style DQN learners in one pipeline: stacked MLPs, replay, target networks, Adam.

The DQN beside RNQL and BPQL in :mod:`torchrl_rnql.batched` (docs/batched.md, "Batched DQN").
Learner ``i`` is what TorchRL's single DQN computes: ``DQNLoss(delay_value=True)`` (TD(0), ``"l2"``
loss, mean over the minibatch) on a ``torchrl.modules.MLP``, ``torch.optim.Adam``,
``clip_grad_norm_`` and a ``HardUpdate`` of the target network, fed from its own replay buffer.
:class:`BatchedMLPQNet` holds the ``N`` networks as stacked parameters and evaluates them with
batched matrix products (``baddbmm``), autograd takes the gradients through them, and one
``torch.optim.Adam`` over the stacked parameters steps every learner (Adam is elementwise);
:class:`BatchedDQNUpdater` holds the replay rings, the target networks, Adam's moments and the
replay-sampling generators. The products and the rings are the package's own where torch.func and
TorchRL's ``ReplayBuffer`` measured slower end to end (``benchmarks/batched_dqn.py``, docs/performance.md).
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl.modules import MLP

from torchrl_rnql.batched_common import check_learners_finite, check_transitions, read_transitions, replay_seed
from torchrl_rnql.defaults import LEARNERS

_DQN = LEARNERS["dqn"]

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
    Q_target(s', a')`` (``gamma`` a float32 tensor, as TorchRL's TD(0) estimator holds it); autograd
    gives the gradient. It is clipped to ``max_grad_norm`` (``clip_grad_norm_``'s rule, per learner's
    norm), then ``torch.optim.Adam`` (:attr:`optimizer`, over the stacked parameters) steps with the
    learner's own step count; after every ``target_update``-th gradient step the target network is
    copied from the online one (``HardUpdate``). An inactive learner stores nothing, samples nothing
    and keeps its weights, target, Adam moments and counters bit for bit.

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

    def __init__(self, net: BatchedMLPQNet, *, gamma: float = _DQN["gamma"], lr: float = _DQN["lr"],
                 replay_size: int = _DQN["replay_size"], batch_size: int = _DQN["batch_size"],
                 target_update: int = _DQN["target_update"], max_grad_norm: Optional[float] = _DQN["max_grad_norm"],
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
        # Adam is elementwise: over the stacked parameters, learner i's rows are its own (see _adam_step);
        # foreach computes what the per-tensor loop computes (the same bits), in fewer calls
        self.optimizer = torch.optim.Adam(list(net.params), lr=self.lr, betas=self.betas, eps=self.eps, foreach=True)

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
            self._store(who, (obs, nxt, a, r, term))
        learning = self.initialized if active is None else self.initialized & active
        loss = torch.full((N,), math.nan, dtype=torch.float64, device=obs.device)
        if bool(learning.any()):
            who = learning.nonzero().flatten()
            loss[who] = self._learn(who, full=who.numel() == N).to(torch.float64)
        return TensorDict(td_error=(y - q).to(torch.float64), q_value=q.to(torch.float64), loss=loss,
                          initialized=self.initialized.clone(), batch_size=[N])

    def _store(self, who: Tensor, transition: tuple[Tensor, ...]) -> None:
        """Write ``transition = (obs, next_obs, action, reward, terminated)`` rows ``who`` into their learners'
        rings, at each learner's cursor."""
        c = self.replay_cursor[who]
        for buf, value in zip(self._replay(), transition):
            buf[who, c] = value[who]
        self.replay_cursor[who] = (c + 1) % self.replay_size
        self.replay_count[who] = (self.replay_count[who] + 1).clamp_max(self.replay_size)

    def _sample(self, who: Tensor) -> list[Tensor]:
        """A minibatch per learner of ``who``, ``(k, batch_size, ...)``: ``batch_size`` indices drawn uniformly
        with replacement from what it stores, ``torch.randint(stored, (batch_size,), generator=g_i)``."""
        sizes = self.replay_count[who].tolist()
        idx = torch.stack([torch.randint(int(s), (self.batch_size,), generator=self.generators[i])
                           for i, s in zip(who.tolist(), sizes)]).to(who.device)
        return [buf[who.unsqueeze(1), idx] for buf in self._replay()]

    def _replay(self) -> tuple[Tensor, ...]:
        return (self.replay_observation, self.replay_next_observation, self.replay_action, self.replay_reward,
                self.replay_terminated)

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
        o, o2, act, rew, ter = self._sample(who)

        def take(t: Tensor) -> Tensor:  # every learner: the tensor itself; some: a copy of their rows
            return t if full else t[who]

        params = [take(p.detach()) for p in self.net.params]
        loss, grads = self.gradients(params, [take(t) for t in self._stacked("target")], o, act, rew, o2, ter)
        k = who.numel()
        if self.max_grad_norm is not None:  # torch.nn.utils.clip_grad_norm_'s rule, per learner
            total = torch.stack([torch.linalg.vector_norm(g.flatten(1), 2, dim=1) for g in grads], 1)
            coef = (self.max_grad_norm / (torch.linalg.vector_norm(total, 2, dim=1) + 1e-6)).clamp(max=1.0)
            grads = [g * coef.view(k, *[1] * (g.ndim - 1)) for g in grads]
        steps = take(self.grad_steps) + 1
        self._adam_step(who, grads, steps, full)
        check_learners_finite(list(self.net.params), int(steps.max()), self.lr)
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

    def _adam_step(self, who: Tensor, grads: list[Tensor], steps: Tensor, full: bool) -> None:
        """``torch.optim.Adam`` on the stacked parameters for learners ``who``, each at its own step count.

        Adam is elementwise, so learner ``i``'s rows of the parameters and moments are its own, but
        a tensor has one step count for the bias corrections: the learners are stepped in groups of
        equal count ``steps`` (one group unless they started or paused at different times), and the
        rows of the others (zero gradients) are put back after each group's step. The moments are
        this module's ``exp_avg_*`` and ``exp_avg_sq_*`` buffers, so a ``state_dict`` holds them.
        """
        params, N = list(self.net.params), self.net.num_learners
        moments = self._stacked("exp_avg") + self._stacked("exp_avg_sq")
        for j, p in enumerate(params):  # the buffers (they move with .to() and load in place) are Adam's state
            state = self.optimizer.state[p]
            state["exp_avg"], state["exp_avg_sq"] = moments[j], moments[len(params) + j]
            state.setdefault("step", torch.tensor(0.0))
        counts = steps.tolist()
        for count in sorted(set(counts)):
            sel = None if len(set(counts)) == 1 else steps == count
            members = who if sel is None else who[sel]
            for p, g in zip(params, grads):
                if full and sel is None:
                    p.grad = g
                else:
                    p.grad = torch.zeros_like(p).index_copy_(0, members, g if sel is None else g[sel])
            rest = None
            if members.numel() < N:
                keep = torch.ones(N, dtype=torch.bool, device=who.device)
                keep[members] = False
                rest = keep.nonzero().flatten()
                saved = [t.data[rest] for t in params + moments]
            for p in params:
                self.optimizer.state[p]["step"].fill_(count - 1)  # Adam adds one, then corrects with it
            self.optimizer.step()
            if rest is not None:
                for t, value in zip(params + moments, saved):
                    t.data[rest] = value
        # p.grad keeps the last group's gradient until the next step replaces it
