"""The switching function (paper eq. 9) that combines two trained behaviour modules.

Nothing here knows about robots beyond the layout of the observation: the first ``num_ranges``
entries are range readings normalised by ``sensor_range``; the rest feed the goal-seeking module.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec

from torchrl_rnql.evaluation import GreedyQPolicy

__all__ = ["BehaviourSwitch", "use_avoidance"]


def _input_dtype(module: nn.Module) -> torch.dtype:
    """The dtype a module computes in: that of its first floating parameter or buffer (float64 if none)."""
    for tensor in (*module.parameters(), *module.buffers()):
        if tensor.is_floating_point():
            return tensor.dtype
    return torch.float64


def use_avoidance(min_range, safe_distance: float):
    """Eq. 9: the avoidance behaviour acts exactly when the nearest range is below the safe distance.

    Works on floats, numpy arrays and tensors (elementwise). Ranges and ``safe_distance`` are in map
    units.
    """
    return min_range < safe_distance


class BehaviourSwitch(TensorDictModuleBase):
    """A greedy TorchRL policy that switches between an avoidance and a goal-seeking Q-network (eq. 9).

    For an observation ``[d_1/d_max, ..., d_n/d_max, g_1, ..., g_k]``: if
    ``min_i d_i < safe_distance`` the action is ``argmax Q_avoid(d/d_max)``, else
    ``argmax Q_goal(g)`` (eq. 18 for each module). Both modules are frozen: no exploration and no
    learning, whatever the exploration mode.

    Args:
        avoidance: Q-network over the ``num_ranges`` normalised ranges (e.g. an ``OSELMQNet``).
        goal_seeking: Q-network over the remaining goal features.
        spec: the action spec (``OneHot`` or ``Categorical``); the action is written in its encoding.

    Keyword Args:
        num_ranges: number of range readings at the front of the observation.
        sensor_range: ``d_max``, the range that normalised the readings (map units).
        safe_distance: ``d_s`` of eq. 9 (map units). Defaults to 15.
        observation_key, action_key: tensordict keys. ``behaviour_key`` receives ``True`` where the
            avoidance module acted.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from torchrl_rnql import BehaviourSwitch, OSELMQNet
        >>> switch = BehaviourSwitch(OSELMQNet(5, 5, 8, seed=0), OSELMQNet(2, 5, 8, seed=1), Categorical(5),
        ...                          num_ranges=5, sensor_range=40.0, safe_distance=15.0)
        >>> obs = torch.tensor([[1.0, 1.0, 0.2, 1.0, 1.0, 0.1, 0.5]])   # 0.2 * 40 = 8 < 15
        >>> bool(switch(TensorDict(observation=obs, batch_size=[1]))["behaviour"])
        True
    """

    def __init__(
        self,
        avoidance: nn.Module,
        goal_seeking: nn.Module,
        spec: TensorSpec,
        *,
        num_ranges: int,
        sensor_range: float,
        safe_distance: float = 15.0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        behaviour_key: NestedKey = "behaviour",
    ) -> None:
        super().__init__()
        if num_ranges < 1:
            raise ValueError(f"num_ranges must be >= 1, got {num_ranges}")
        if not sensor_range > 0:
            raise ValueError(f"sensor_range must be > 0, got {sensor_range}")
        if not safe_distance > 0:
            raise ValueError(f"safe_distance must be > 0, got {safe_distance}")
        self.avoidance = avoidance
        self.goal_seeking = goal_seeking
        self.spec = spec
        self.num_ranges = int(num_ranges)
        self.sensor_range = float(sensor_range)
        self.safe_distance = float(safe_distance)
        self.observation_key = observation_key
        self.action_key = action_key
        self.behaviour_key = behaviour_key
        self.in_keys = [observation_key]
        self.out_keys = [action_key, behaviour_key]
        self._one_hot = "onehot" in type(spec).__name__.lower()

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        if obs.shape[-1] <= self.num_ranges:
            raise ValueError(
                f"{self.observation_key!r} has {obs.shape[-1]} entries; the switch needs {self.num_ranges} ranges "
                "followed by the goal features"
            )
        ranges, goal = obs[..., : self.num_ranges], obs[..., self.num_ranges :]
        avoid = use_avoidance(ranges.min(-1).values * self.sensor_range, self.safe_distance)
        # each module reads its own dtype: float64 for an OSELMQNet (a float32 cast could flip near-ties),
        # float32 for a DQN module (a torchrl MLP)
        q_avoid = self.avoidance(ranges.to(_input_dtype(self.avoidance)))
        q_goal = self.goal_seeking(goal.to(_input_dtype(self.goal_seeking)))
        index = torch.where(avoid, q_avoid.argmax(-1), q_goal.argmax(-1))
        if self._one_hot:
            action = torch.nn.functional.one_hot(index, self.spec.shape[-1]).to(self.spec.dtype)
        else:
            action = index.to(self.spec.dtype)
        tensordict.set(self.action_key, action)
        tensordict.set(self.behaviour_key, avoid.unsqueeze(-1))
        return tensordict

    def numpy_policy(self) -> Callable[[np.ndarray], int]:
        """The same switch as a frozen numpy callable ``obs -> action index`` for long greedy runs.

        Needs both modules to be ``OSELMQNet``-like (``hidden`` and ``beta``); see
        :class:`~torchrl_rnql.evaluation.GreedyQPolicy`.
        """
        n, d_max, d_s = self.num_ranges, self.sensor_range, self.safe_distance
        avoid = GreedyQPolicy(self.avoidance, observation_slice=slice(0, n))
        goal = GreedyQPolicy(self.goal_seeking, observation_slice=slice(n, None))

        def policy(observation: np.ndarray) -> int:
            if use_avoidance(float(np.min(observation[:n])) * d_max, d_s):
                return avoid(observation)
            return goal(observation)

        return policy
