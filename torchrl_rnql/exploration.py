"""Boltzmann (softmax) exploration over Q-values (paper eq. 19-20), one implementation:
:class:`BatchedBoltzmann` explores for ``N`` learners, each with its own schedule and generator, and
:class:`BoltzmannModule`, the TorchRL module of one learner, is it at ``N = 1``."""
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
            number or ``N`` numbers (defaults 1.0, 0.02, 0.999, the table :data:`~torchrl_rnql.defaults.BOLTZMANN`).
        block_size: uniforms drawn per generator at a time.
        action_value_key, action_key: where the Q-values are read and the action written.
        action_mask_key: where a boolean mask of the allowed actions is read (``True`` = allowed;
            masked actions get probability 0 and are never the greedy action); ``None``: no mask.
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
                 action_key: NestedKey = "action", action_mask_key: NestedKey | None = None, device=None) -> None:
        super().__init__()
        seeds, n = [int(s) for s in seeds], len(seeds)
        t0, tmin, dec = (per_learner_values(v, n, k) for v, k in ((temperature, "temperature"),
                                                            (temperature_min, "temperature_min"), (decay, "decay")))
        if n < 1 or int(block_size) < 1:
            raise ValueError(f"need at least one seed and block_size >= 1, got {n} seeds, block_size={block_size}")
        if not bool(((t0 > 0) & (tmin > 0)).all()):
            raise ValueError(f"temperature and temperature_min must be > 0, got {temperature} and {temperature_min}")
        if not bool((tmin <= t0).all()):
            raise ValueError(f"temperature_min ({temperature_min}) must not exceed temperature ({temperature})")
        if not bool(((dec > 0) & (dec <= 1)).all()):
            raise ValueError(f"decay must be in (0, 1], got {decay}")
        self.num_learners, self.seeds, self.block_size = n, seeds, int(block_size)
        self.action_value_key, self.action_key, self.action_mask_key = action_value_key, action_key, action_mask_key
        self.in_keys = [action_value_key] + ([] if action_mask_key is None else [action_mask_key])
        self.out_keys = [action_key]
        for name, value in (("temperature_init", t0), ("temperature_min", tmin), ("decay", dec), ("_temperature", t0)):
            self.register_buffer(name, value.clone().to(device))
        # The frame counts are the state; the temperatures are computed from them in closed form, so a
        # resumed run anneals bit-identically and no rounding accumulates over 50,000 steps.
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

    def _logits(self, action_value: Tensor, action_mask: Optional[Tensor]) -> Tensor:
        T = self._temperature.view(-1, *([1] * (action_value.ndim - 1)))
        logits = action_value.to(torch.float64) / T
        if action_mask is None:
            return logits
        action_mask = action_mask.to(torch.bool)
        if not bool(action_mask.any(-1).all()):
            raise ValueError(f"{self.action_mask_key!r}: every row of the action mask must allow an action.")
        return logits.masked_fill(~action_mask, float("-inf"))

    def probabilities(self, action_value: Tensor, action_mask: Optional[Tensor] = None) -> Tensor:
        """``softmax(Q_i / T_i)`` per learner (eq. 19), float64, the shape of ``action_value``."""
        return torch.softmax(self._logits(action_value, action_mask), dim=-1)

    def sample(self, action_value: Tensor, action_mask: Optional[Tensor] = None) -> Tensor:
        """An action per learner (and row) from ``softmax(Q / T)``: the inverse CDF of its next uniform."""
        if action_value.shape[0] != self.num_learners or action_value.ndim not in (2, 3):
            raise ValueError(f"action_value must be ({self.num_learners}, [B,] A), got {tuple(action_value.shape)}")
        cdf = self.probabilities(action_value, action_mask).cumsum(-1)
        total = cdf[..., -1]  # about 1 per row: their sum is finite exactly when every row's is
        if not math.isfinite(float(total.sum())):  # else every NaN row would pick action 0
            from torchrl_rnql.errors import DivergenceError

            bad = (~torch.isfinite(total).reshape(self.num_learners, -1).all(1)).nonzero().flatten().tolist()
            what = f"the Q-values of learners {bad}"
            raise DivergenceError(f"{what} became NaN or inf: the weights overflowed", what=what, learners=bad)
        u = self.uniforms(cdf[0].numel() // cdf.shape[-1]).reshape(total.shape).to(cdf.device)
        # the number of CDF entries below u * total: the sampled action (a masked action adds nothing to
        # the CDF, so with a mask the entries at it count too, which skips it even for a uniform of 0)
        index = torch.searchsorted(cdf, (u * total).unsqueeze(-1), right=action_mask is not None).squeeze(-1)
        return index.clamp_max(cdf.shape[-1] - 1)

    def _mask(self, tensordict: TensorDictBase) -> Optional[Tensor]:
        if self.action_mask_key is None:
            return None
        mask = tensordict.get(self.action_mask_key, None)
        if mask is None:
            raise KeyError(f"Action mask key {self.action_mask_key!r} not found in the tensordict.")
        return mask

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q, mask = tensordict.get(self.action_value_key), self._mask(tensordict)
        if exploration_type() in (ExplorationType.RANDOM, None):
            return tensordict.set(self.action_key, self.sample(q, mask))
        return tensordict.set(self.action_key, (q if mask is None else q.masked_fill(~mask.to(torch.bool),
                                                                                      float("-inf"))).argmax(-1))


class BoltzmannModule(BatchedBoltzmann):
    """Boltzmann (softmax) exploration over Q-values (eq. 19-20) for one learner: :class:`BatchedBoltzmann`
    at ``N = 1``, as a TorchRL exploration module.

    p(a | s) = softmax(Q(s, .) / T), with the temperature annealed per step (docs/torchrl.md):
    T_t = max(T_min, T_0 * decay^t), t the number of frames passed to :meth:`step`.

    It behaves like :class:`torchrl.modules.EGreedyModule`: append it after a
    :class:`~torchrl.modules.QValueActor` in a :class:`~tensordict.nn.TensorDictSequential`. When
    :func:`torchrl.envs.utils.exploration_type` is ``RANDOM`` (a collector's default) or unset, it
    replaces the action with a sample from the softmax, for Q-values of any batch shape; in any other
    mode (``DETERMINISTIC``, the greedy evaluation mode, eq. 18) it leaves the greedy action untouched.
    Call :meth:`step` in the training loop to anneal the temperature.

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
        seed (int, optional): seed of the module's own generator (a learner's exploration stream,
            :func:`~torchrl_rnql.batched_common.exploration_seed` of it, as in a batch). ``None`` draws
            the seed from torch's global RNG when the module is built, so ``torch.manual_seed`` before
            building it makes a run reproducible.
        device (torch.device, optional): device of the buffers. They follow ``.to(device)``; casts
            (``.float()``, ``.double()``, e.g. of a whole policy) leave them in float64, so the
            annealing schedule does not depend on the policy's dtype.

    The generator's state and its unused uniforms are in the state_dict, so a module loaded from a
    checkpoint goes on with the same samples.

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
        >>> explore = BoltzmannModule(spec, temperature=1.0, decay=0.99, seed=0)
        >>> policy = TensorDictSequential(actor, explore)
        >>> td = policy(TensorDict(observation=torch.zeros(5, 2), batch_size=[5]))
        >>> td["action"].shape
        torch.Size([5])
        >>> explore.step(100)
        >>> round(explore.temperature, 4)
        0.366
    """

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
        seed: Optional[int] = None,
        device: torch.device | str | None = None,
    ) -> None:
        if isinstance(spec, Composite):
            spec = spec[action_key]
        action_space = _find_action_space(spec)
        if action_space not in ("one_hot", "categorical"):
            raise ValueError(
                f"BoltzmannModule supports one-hot and categorical action specs, got {type(spec).__name__}."
            )
        if seed is None:
            seed = int(torch.randint(0, 2**62, (1,)).item())
        super().__init__([seed], temperature=temperature, temperature_min=temperature_min, decay=decay,
                         action_value_key=action_value_key, action_key=action_key, action_mask_key=action_mask_key,
                         device=device)
        self._spec, self.action_space = spec, action_space

    @property
    def spec(self) -> TensorSpec:
        return self._spec

    @property
    def temperature(self) -> float:
        """The current temperature T_t."""
        return float(self._temperature[0])

    def step(self, frames: int = 1) -> None:
        """Advance the annealing by ``frames`` frames: T = max(T_min, T_0 * decay^t)."""
        super().step(frames)

    def probabilities(self, action_value: Tensor, action_mask: Optional[Tensor] = None) -> Tensor:
        """Softmax action probabilities softmax(Q / T) (eq. 19), shape of ``action_value``."""
        return super().probabilities(action_value.unsqueeze(0), None if action_mask is None
                                     else action_mask.unsqueeze(0))[0]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action_value, mask = tensordict.get(self.action_value_key), self._mask(tensordict)
        num_actions, batch_shape = action_value.shape[-1], action_value.shape[:-1]
        index = self.sample(action_value.reshape(1, -1, num_actions),
                            None if mask is None else mask.reshape(1, -1, num_actions)).reshape(batch_shape)
        previous = tensordict.get(self.action_key, None)
        if self.action_space == "one_hot":
            dtype = previous.dtype if previous is not None else self._spec.dtype
            action = torch.nn.functional.one_hot(index, num_actions).to(dtype)
        elif previous is not None:
            action = index.reshape(previous.shape).to(previous.dtype)
        else:
            action = index.reshape(*batch_shape, *self._spec.shape).to(self._spec.dtype)
        return tensordict.set(self.action_key, action)
