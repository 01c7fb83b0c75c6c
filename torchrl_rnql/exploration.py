"""Boltzmann (softmax) exploration over Q-values (paper eq. 19-20): one learner (:class:`BoltzmannModule`)
and ``N`` learners with their own generators (:class:`BatchedBoltzmann`, also in :mod:`torchrl_rnql.batched`)."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from torch import Tensor
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl.data import Composite, TensorSpec
from torchrl.data.utils import _find_action_space
from torchrl.envs.utils import exploration_type, ExplorationType

from torchrl_rnql.batched_common import UniformStreams, per_learner_values
from torchrl_rnql.defaults import BOLTZMANN
from torchrl_rnql.oselm._dtype import KeepBufferDtypes

__all__ = ["BatchedBoltzmann", "BoltzmannModule"]


class BoltzmannModule(KeepBufferDtypes, TensorDictModuleBase):
    """Boltzmann (softmax) exploration over Q-values (eq. 19-20).

    p(a | s) = softmax(Q(s, .) / T), with the temperature annealed per step (docs/torchrl.md):
    T_t = max(T_min, T_0 * decay^t), t the number of frames passed to :meth:`step`.

    It behaves like :class:`torchrl.modules.EGreedyModule`: append it after a
    :class:`~torchrl.modules.QValueActor` in a :class:`~tensordict.nn.TensorDictSequential`. When
    :func:`torchrl.envs.utils.exploration_type` is ``RANDOM`` (a collector's default) or unset, it
    replaces the action with a sample from the softmax; in any other mode (``DETERMINISTIC``, the
    greedy evaluation mode, eq. 18) it leaves the greedy action untouched. Call :meth:`step` in the
    training loop to anneal the temperature.

    Args:
        spec (TensorSpec): the action spec, :class:`~torchrl.data.OneHot` or
            :class:`~torchrl.data.Categorical` (or a :class:`~torchrl.data.Composite` holding it under
            ``action_key``). The written action follows its encoding.

    Keyword Args:
        temperature (float): initial temperature T_0 > 0. Defaults to 1.0.
        temperature_min (float): floor T_min > 0. Defaults to 0.02.
        decay (float): per-frame decay factor, in (0, 1]. Defaults to 0.999.
        action_value_key (NestedKey): where the Q-values are read. Defaults to ``"action_value"``.
        action_key (NestedKey): where the action is written. Defaults to ``"action"``.
        action_mask_key (NestedKey, optional): boolean mask of allowed actions (``True`` = allowed);
            masked actions get probability 0. Defaults to ``None`` (no mask).
        device (torch.device, optional): device of the temperature buffers. They follow
            ``.to(device)``; casts (``.float()``, ``.double()``, e.g. of a whole policy) leave them in
            float64, so the annealing schedule does not depend on the policy's dtype.

    The sampling uses torch's global RNG, like ``EGreedyModule``; seed it (``torch.manual_seed``) for
    reproducible runs, and save its state (``torch.get_rng_state()``) with a checkpoint.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictSequential
        >>> from torchrl.data import Categorical
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from torchrl.modules import QValueActor
        >>> from torchrl_rnql import BoltzmannModule, OSELMQNet
        >>> spec = Categorical(3)
        >>> actor = QValueActor(OSELMQNet(2, 3, 16, seed=0), spec=spec, in_keys=["observation"])
        >>> explore = BoltzmannModule(spec, temperature=1.0, decay=0.99)
        >>> policy = TensorDictSequential(actor, explore)
        >>> td = policy(TensorDict(observation=torch.zeros(5, 2), batch_size=[5]))
        >>> td["action"].shape
        torch.Size([5])
        >>> explore.step(100)
        >>> round(explore.temperature, 4)
        0.366
    """

    _keep_dtype_buffers = ("temperature_init", "temperature_min", "_temperature")

    def __init__(
        self,
        spec: TensorSpec,
        *,
        temperature: float = BOLTZMANN["temperature"],
        temperature_min: float = BOLTZMANN["temperature_min"],
        decay: float = BOLTZMANN["decay"],
        action_value_key: NestedKey = "action_value",
        action_key: NestedKey = "action",
        action_mask_key: NestedKey | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if not temperature > 0 or not temperature_min > 0:
            raise ValueError(
                f"temperature and temperature_min must be > 0, got {temperature} and {temperature_min}."
            )
        if temperature_min > temperature:
            raise ValueError(
                f"temperature_min ({temperature_min}) must not exceed temperature ({temperature})."
            )
        if not 0 < decay <= 1:
            raise ValueError(f"decay must be in (0, 1], got {decay}.")
        super().__init__()
        self.action_value_key = action_value_key
        self.action_key = action_key
        self.action_mask_key = action_mask_key
        in_keys = [action_value_key]
        if action_mask_key is not None:
            in_keys.append(action_mask_key)
        self.in_keys = in_keys
        self.out_keys = [action_key]

        if isinstance(spec, Composite):
            spec = spec[action_key]
        self._spec = spec
        self.action_space = _find_action_space(spec)
        if self.action_space not in ("one_hot", "categorical"):
            raise ValueError(
                f"BoltzmannModule supports one-hot and categorical action specs, got {type(spec).__name__}."
            )
        self.decay = float(decay)
        self.register_buffer(
            "temperature_init", torch.tensor(float(temperature), dtype=torch.float64, device=device)
        )
        self.register_buffer(
            "temperature_min", torch.tensor(float(temperature_min), dtype=torch.float64, device=device)
        )
        # The frame counter is the state; the temperature is recomputed from it in closed form, so
        # a resumed run anneals bit-identically and no rounding accumulates over 50,000 steps.
        self.register_buffer("frames", torch.zeros((), dtype=torch.int64, device=device))
        self.register_buffer(
            "_temperature", torch.tensor(float(temperature), dtype=torch.float64, device=device)
        )

    @property
    def spec(self) -> TensorSpec:
        return self._spec

    @property
    def temperature(self) -> float:
        """The current temperature T_t."""
        return float(self._temperature)

    def step(self, frames: int = 1) -> None:
        """Advance the annealing by ``frames`` frames: T = max(T_min, T_0 * decay^t)."""
        self.frames.add_(int(frames))
        t = torch.maximum(
            self.temperature_min,
            self.temperature_init * self.decay ** self.frames.to(torch.float64),
        )
        self._temperature.copy_(t)

    def probabilities(
        self, action_value: torch.Tensor, action_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Softmax action probabilities softmax(Q / T) (eq. 19), shape of ``action_value``."""
        logits = action_value.to(torch.float64) / self._temperature
        if action_mask is not None:
            action_mask = action_mask.to(torch.bool)
            if not action_mask.any(-1).all():
                raise ValueError(
                    f"{self.action_mask_key!r}: every row of the action mask must allow an action."
                )
            logits = logits.masked_fill(~action_mask, float("-inf"))
        return torch.softmax(logits, dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action_value = tensordict.get(self.action_value_key)
        mask = None
        if self.action_mask_key is not None:
            mask = tensordict.get(self.action_mask_key, None)
            if mask is None:
                raise KeyError(f"Action mask key {self.action_mask_key!r} not found in the tensordict.")
        probs = self.probabilities(action_value, mask)
        num_actions = probs.shape[-1]
        batch_shape = probs.shape[:-1]
        try:
            index = torch.multinomial(probs.reshape(-1, num_actions), 1).reshape(batch_shape)
        except RuntimeError:
            if bool(torch.isfinite(action_value).all()):
                raise
            from torchrl_rnql.errors import DivergenceError

            raise DivergenceError("the Q-values became NaN or inf: the weights overflowed") from None

        previous = tensordict.get(self.action_key, None)
        if self.action_space == "one_hot":
            dtype = previous.dtype if previous is not None else self._spec.dtype
            action = torch.nn.functional.one_hot(index, num_actions).to(dtype)
        else:
            if previous is not None:
                action = index.reshape(previous.shape).to(previous.dtype)
            else:
                action = index.reshape(*batch_shape, *self._spec.shape).to(self._spec.dtype)
        tensordict.set(self.action_key, action)
        return tensordict




class BatchedBoltzmann(UniformStreams, KeepBufferDtypes, TensorDictModuleBase):
    """Boltzmann exploration (eq. 19-20) for ``N`` learners, each with its own schedule and generator.

    Learner ``i`` samples from ``softmax(Q_i / T_i)`` with ``T_i = max(T_min_i, T0_i decay_i^t_i)``,
    ``t_i`` its own frame count (:meth:`step`). Its action is the inverse CDF of one uniform from
    its own CPU ``torch.Generator``, seeded with :func:`exploration_seed` of ``seeds[i]``, so its
    samples do not depend on ``N`` or on the other learners. The uniforms are drawn ``block_size`` at
    a time per generator (``torch.rand(block_size, dtype=float64)``) and used in order, one per
    learner and call (``B`` for Q-values ``(N, B, A)``); the generators' states and the unused
    uniforms are in the state_dict. In a mode other than ``RANDOM`` (or unset) it writes the greedy
    action (the first maximum) and draws nothing. Actions are int64 indices ``(N,)``.

    Args:
        seeds: one seed per learner (``N = len(seeds)``).

    Keyword Args:
        temperature, temperature_min, decay: ``T0``, ``T_min`` and the per-frame decay, each one
            number or ``N`` numbers (defaults 1.0, 0.02, 0.999, as :class:`BoltzmannModule`).
        block_size: uniforms drawn per generator at a time.
        action_value_key, action_key: where the Q-values are read and the action written.
        device: device of the buffers.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_rnql.batched import BatchedBoltzmann
        >>> explore = BatchedBoltzmann([0, 1, 2], temperature=[1.0, 0.5, 0.1], decay=0.99)
        >>> explore(TensorDict(action_value=torch.zeros(3, 4), batch_size=[3]))["action"].shape
        torch.Size([3])
        >>> explore.step(10, active=torch.tensor([True, False, True]))
        >>> explore.frames.tolist()
        [10, 0, 10]
    """

    _keep_dtype_buffers = ("temperature_init", "temperature_min", "decay", "_temperature", "_uniforms")

    def __init__(self, seeds: Sequence[int], *, temperature=BOLTZMANN["temperature"],
                 temperature_min=BOLTZMANN["temperature_min"], decay=BOLTZMANN["decay"],
                 block_size: int = 256, action_value_key: NestedKey = "action_value",
                 action_key: NestedKey = "action", device=None) -> None:
        super().__init__()
        seeds, n = [int(s) for s in seeds], len(seeds)
        t0, tmin, dec = (per_learner_values(v, n, k) for v, k in ((temperature, "temperature"),
                                                            (temperature_min, "temperature_min"), (decay, "decay")))
        if n < 1 or int(block_size) < 1:
            raise ValueError(f"need at least one seed and block_size >= 1, got {n} seeds, block_size={block_size}")
        if not bool(((tmin > 0) & (tmin <= t0) & (dec > 0) & (dec <= 1)).all()):
            raise ValueError("temperatures must be > 0 with temperature_min <= temperature, and decay in (0, 1]")
        self.num_learners, self.seeds, self.block_size = n, seeds, int(block_size)
        self.in_keys, self.out_keys = [action_value_key], [action_key]
        self.action_value_key, self.action_key = action_value_key, action_key
        for name, value in (("temperature_init", t0), ("temperature_min", tmin), ("decay", dec), ("_temperature", t0)):
            self.register_buffer(name, value.clone().to(device))
        self.register_buffer("frames", torch.zeros(n, dtype=torch.int64, device=device))
        self._init_streams(device)

    @property
    def temperature(self) -> Tensor:
        """The current temperatures ``T_i``, ``(N,)`` float64."""
        return self._temperature

    def step(self, frames: int = 1, active: Optional[Tensor] = None) -> None:
        """Advance the schedule of every learner (or of those with ``active[i]``) by ``frames`` frames."""
        if active is None:
            self.frames.add_(int(frames))
        else:
            self.frames.add_(active.to(self.frames.device), alpha=int(frames))
        # T_i on the host, one scalar libm pow per learner: the same whatever N (no SIMD lanes), and
        # about a tenth of the tensor ops' cost at N = 20 (docs/performance.md, "Batched learners")
        temps = [max(t_min, t0 * math.pow(dec, float(t))) for t0, t_min, dec, t in
                 zip(self.temperature_init.tolist(), self.temperature_min.tolist(), self.decay.tolist(),
                     self.frames.tolist())]
        self._temperature.copy_(torch.tensor(temps, dtype=torch.float64))

    def probabilities(self, action_value: Tensor) -> Tensor:
        """``softmax(Q_i / T_i)`` per learner (eq. 19), float64, the shape of ``action_value``."""
        T = self._temperature.view(-1, *([1] * (action_value.ndim - 1)))
        return torch.softmax(action_value.to(torch.float64) / T, dim=-1)

    def sample(self, action_value: Tensor) -> Tensor:
        """An action per learner (and row) from ``softmax(Q / T)``: the inverse CDF of its next uniform."""
        if action_value.shape[0] != self.num_learners or action_value.ndim not in (2, 3):
            raise ValueError(f"action_value must be ({self.num_learners}, [B,] A), got {tuple(action_value.shape)}")
        cdf = self.probabilities(action_value).cumsum(-1)
        if not bool(torch.isfinite(cdf[..., -1]).all()):  # else every NaN row would pick action 0
            from torchrl_rnql.errors import DivergenceError

            bad = (~torch.isfinite(cdf[..., -1]).reshape(self.num_learners, -1).all(1)).nonzero().flatten().tolist()
            what = f"the Q-values of learners {bad}"
            raise DivergenceError(f"{what} became NaN or inf: the weights overflowed", what=what, learners=bad)
        u = self.uniforms(cdf[0].numel() // cdf.shape[-1]).reshape(cdf.shape[:-1]).to(cdf.device)
        index = (cdf < (u * cdf[..., -1]).unsqueeze(-1)).sum(-1)
        return index.clamp_max(cdf.shape[-1] - 1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self.action_value_key)
        explore = exploration_type() in (ExplorationType.RANDOM, None)
        return tensordict.set(self.action_key, self.sample(q) if explore else q.argmax(-1))
