"""What every batched learner shares: seeds of its random streams and the check of a transition batch.

Used by :mod:`torchrl_rnql.batched` (RNQL, BPQL) and :mod:`torchrl_rnql.batched_dqn` (DQN); it
imports neither, so both can import it (docs/batched.md).
"""
from __future__ import annotations

from typing import Optional

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

__all__ = ["UniformStreams", "check_learners_finite", "check_transitions", "exploration_seed", "per_learner_values", "read_transitions",
           "replay_seed"]

_M64 = (1 << 64) - 1


def exploration_seed(seed: int) -> int:
    """SplitMix64 of ``seed`` (63 bits), the exploration generator's seed: not ``seed`` itself, whose
    generator would replay the numbers that drew the hidden weights."""
    z = (int(seed) + 0x9E3779B97F4A7C15) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return (z ^ (z >> 31)) >> 1


def replay_seed(seed: int) -> int:
    """The seed of a learner's replay-sampling generator: :func:`exploration_seed` applied twice, so
    it replays neither the exploration's numbers nor those that drew the initial weights.

    Examples:
        >>> from torchrl_rnql.batched_common import exploration_seed, replay_seed
        >>> replay_seed(3) == exploration_seed(exploration_seed(3)) != exploration_seed(3)
        True
    """
    return exploration_seed(exploration_seed(seed))


def read_transitions(batch: TensorDictBase, key: NestedKey, num_actions: int):
    """``(obs, action, reward, next_obs, terminated)`` of a batch; a one-hot action becomes indices."""
    action = batch.get("action")
    if action.ndim == 2 and action.shape[-1] == num_actions > 1:
        action = action.argmax(-1)
    return (batch.get(key), action, batch.get(("next", "reward")), batch.get(("next", key)),
            batch.get(("next", "terminated")))


def check_transitions(N: int, d: int, A: int, device, observation, action, reward, next_observation,
                      terminated, active: Optional[Tensor]):
    """One transition per learner, checked before anything is written; a ValueError names the problem.

    Returns ``(obs, next_obs, action (N,) int64, reward (N,) f64, terminated (N,) bool, active)``.
    Rows of inactive learners are not checked for NaN or range (a finished environment may hold anything).
    """
    for name, x in (("observation", observation), ("next observation", next_observation)):
        if not isinstance(x, Tensor) or tuple(x.shape) != (N, d) or not x.is_floating_point():
            raise ValueError(f"{name} must be a floating tensor of shape ({N}, {d}), got {getattr(x, 'shape', x)}")
    for name, x in (("action", action), ("reward", reward), ("terminated", terminated), ("active", active)):
        if x is not None and (not isinstance(x, Tensor) or x.numel() != N or x.shape[0] != N):
            raise ValueError(f"{name} must have shape ({N},) or ({N}, 1), got {getattr(x, 'shape', x)}")
    if action.is_floating_point() or not reward.is_floating_point() or (active is not None and active.dtype != torch.bool):
        raise ValueError("action must hold integer indices, reward floats and active booleans")
    for name, x in (("observation", observation), ("next observation", next_observation), ("action", action),
                    ("reward", reward), ("terminated", terminated), ("active", active)):
        if x is not None and x.device != device:
            raise ValueError(f"{name} is on {x.device}, but the network is on {device}: move the batch.")
    active = None if active is None else active.reshape(N)
    action, reward = action.reshape(N).to(torch.int64), reward.reshape(N).to(torch.float64)
    terminated = terminated.reshape(N).to(torch.bool)
    total = observation.sum(-1) + next_observation.sum(-1) + reward
    lo, hi = torch.aminmax(action)
    if bool(torch.isfinite(total).all()) and int(lo) >= 0 and int(hi) < A:  # all well: no masks to combine
        return observation, next_observation, action, reward, terminated, active
    ok = torch.isfinite(total) & (action >= 0) & (action < A)
    if active is not None:
        ok |= ~active
    if not bool(ok.all()):
        raise ValueError(f"learners {(~ok).nonzero().flatten().tolist()}: observations or rewards hold NaN "
                         f"or inf, or an action is outside [0, {A}).")
    return observation, next_observation, action, reward, terminated, active


def check_learners_finite(params: list[Tensor], step: int, lr: float) -> None:
    """Raise :class:`~torchrl_rnql.updaters.DivergenceError` naming the learners (rows of the stacked
    ``params``) that hold a NaN or inf after learning step ``step``: one reduction per tensor, one sync."""
    sums = torch.stack([p.detach().flatten(1).sum(1) for p in params], 1)  # (N, tensors)
    if bool(torch.isfinite(sums).all()):
        return
    from torchrl_rnql.errors import DivergenceError, divergence_message

    bad = (~torch.isfinite(sums).all(1)).nonzero().flatten().tolist()
    raise DivergenceError(divergence_message(f"the weights of learners {bad}", step, lr), step=step, learners=bad)


def per_learner_values(value, n: int, name: str) -> Tensor:
    """``value`` (a number or ``n`` numbers) as ``n`` float64 values, one per learner."""
    t = torch.as_tensor(value, dtype=torch.float64).flatten()
    if t.numel() not in (1, n):
        raise ValueError(f"{name} must be a number or {n} numbers, got {t.numel()}")
    return t.expand(n).clone()


class UniformStreams:
    """Mixin of the batched explorations: one CPU ``torch.Generator`` per learner, seeded with
    :func:`exploration_seed` of its seed, drawn ``block_size`` uniforms at a time
    (``torch.rand(block_size, dtype=float64)``) and used in order, so a learner's numbers do not
    depend on ``N``. The generators' states and the unused uniforms are in the state_dict. The host
    class sets ``num_learners``, ``seeds`` and ``block_size`` and calls :meth:`_init_streams`.
    """

    def _init_streams(self, device) -> None:
        self.generators = [torch.Generator().manual_seed(exploration_seed(s)) for s in self.seeds]
        self.register_buffer("_uniforms", torch.zeros(self.num_learners, self.block_size, dtype=torch.float64,
                                                      device=device))
        self._used = self.block_size  # uniforms of the current block already used (host side): draw first

    def get_extra_state(self) -> dict:
        return {"generators": [g.get_state() for g in self.generators], "used": self._used}

    def set_extra_state(self, state: dict) -> None:
        if len(state["generators"]) != self.num_learners:
            raise ValueError(f"checkpoint has {len(state['generators'])} generators, this module {self.num_learners}")
        for g, s in zip(self.generators, state["generators"]):
            g.set_state(s)
        self._used = int(state["used"])

    def uniforms(self, k: int) -> Tensor:
        """The next ``k`` uniforms of every learner's stream, ``(N, k)`` float64."""
        out, k = [], int(k)
        while k > 0:
            if self._used == self.block_size:  # the next block of every generator
                self._uniforms.copy_(torch.stack([torch.rand(self.block_size, generator=g, dtype=torch.float64)
                                                  for g in self.generators]))
                self._used = 0
            take = min(k, self.block_size - self._used)
            out.append(self._uniforms[:, self._used:self._used + take].clone())  # the next block overwrites it
            self._used, k = self._used + take, k - take
        return out[0] if len(out) == 1 else torch.cat(out, 1)
