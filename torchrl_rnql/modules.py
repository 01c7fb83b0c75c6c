"""TorchRL modules for random neural Q-learning.

- :class:`OSELMQNet`: the Q-network Q(s) = h(s) beta of eq. 10-12 (a fixed random hidden layer and
  linear output weights), a drop-in replacement for the MLP inside :class:`torchrl.modules.QValueActor`.

Exploration lives in :mod:`torchrl_rnql.exploration`, the switch of eq. 9 in :mod:`torchrl_rnql.switch`.
"""
from __future__ import annotations

from typing import Any

import torch
from torch import nn

from torchrl_rnql.oselm import RandomHiddenLayer
from torchrl_rnql.oselm._atomic import AtomicLoadStateDict
from torchrl_rnql.oselm._checks import check_state_tensor

__all__ = ["OSELMQNet"]


class OSELMQNet(AtomicLoadStateDict, nn.Module):
    """Single-hidden-layer Q-network Q(s) = h(s) beta (eq. 10-12).

    The hidden layer h (eq. 10-11, :class:`~torchrl_rnql.oselm.RandomHiddenLayer`) is drawn once from a
    seeded generator. Its weights are buffers, so no optimizer or target updater ever sees them, unless
    ``trainable_hidden=True`` (the BPQL baseline), where they become parameters.

    The output weights ``beta`` (``num_hidden x num_actions``) are an :class:`torch.nn.Parameter`
    initialised at zero (a zero Q prior), so TorchRL's :class:`~torchrl.objectives.HardUpdate`
    and :class:`~torchrl.objectives.SoftUpdate` track them. RNQL changes them in place, in closed form,
    through :class:`~torchrl_rnql.OSELMUpdater`.

    Everything is computed in ``dtype`` (float64 by default, as recursive least squares needs); the
    returned Q-values have the floating dtype of the input, so the network drops into a float32
    pipeline exactly where an MLP would. ``.to(device)``, ``.float()`` and ``.double()`` move and cast
    ``beta`` and the hidden weights together. :meth:`reset_parameters` returns to the zero prior and
    re-draws the hidden layer from its seed.

    Args:
        in_features (int): size of the observation.
        num_actions (int): number of discrete actions m (one Q-value each).
        num_hidden (int): number of hidden nodes L.

    Keyword Args:
        activation (str): ``"sigmoid"`` (additive nodes, the paper's choice), ``"tanh"`` or ``"rbf"``.
        seed (int, optional): seed of the hidden-layer draw. ``None`` draws from torch's global RNG.
        trainable_hidden (bool): make the hidden weights parameters (BPQL). Defaults to ``False``.
        hidden_scale (float): spread of the random hidden weights (``RandomHiddenLayer``'s ``scale``).
            Defaults to 1.
        dtype (torch.dtype): dtype of the hidden layer and of ``beta``. Defaults to ``torch.float64``.
        device (torch.device, optional): device of the weights.

    Examples:
        >>> import torch
        >>> from torchrl.data import OneHot
        >>> from torchrl.modules import QValueActor
        >>> from torchrl_rnql import OSELMQNet
        >>> net = OSELMQNet(4, 2, 64, seed=0)
        >>> actor = QValueActor(net, spec=OneHot(2), in_keys=["observation"])
        >>> net(torch.zeros(3, 4)).dtype, net(torch.zeros(3, 4)).shape
        (torch.float32, torch.Size([3, 2]))
    """

    def __init__(
        self,
        in_features: int,
        num_actions: int,
        num_hidden: int,
        *,
        activation: str = "sigmoid",
        seed: int | None = None,
        trainable_hidden: bool = False,
        hidden_scale: float = 1.0,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}.")
        self.in_features = int(in_features)
        self.num_actions = int(num_actions)
        self.num_hidden = int(num_hidden)
        self.hidden = RandomHiddenLayer(
            in_features,
            num_hidden,
            activation=activation,
            seed=seed,
            trainable=trainable_hidden,
            scale=hidden_scale,
            dtype=dtype,
            device=device,
        )
        self.beta = nn.Parameter(
            torch.zeros(num_hidden, num_actions, dtype=dtype, device=device)
        )

    def reset_parameters(self) -> None:
        """Back to the state after construction: ``beta = 0`` (the zero Q prior) and the hidden layer
        drawn again from its seed (the same weights for a set ``seed``, fresh ones for ``None``).

        Everything is written in place, so dtype, device and tensor identity are kept: a TorchRL
        loss built on this network (``LossModule.reset_parameters_recursive``) and an optimizer
        see the new values. An :class:`~torchrl_rnql.OSELMUpdater` on it keeps its own state (P,
        the stored initial chunk); build a new one to start learning over. With ``seed=None`` every
        call draws afresh, so a loss's ``reset_parameters_recursive`` gives its online and target
        copies different hidden layers: set a seed, or copy the target with a ``HardUpdate`` step.
        """
        self.hidden.reset_parameters()
        with torch.no_grad():
            self.beta.zero_()

    def features(self, observation: torch.Tensor) -> torch.Tensor:
        """The hidden-layer output H = h(s), shape ``(..., num_hidden)``, in the layer dtype (eq. 10-11)."""
        return self.hidden(observation)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Q-values h(s) beta, shape ``(..., num_actions)``, in the input's floating dtype (eq. 12)."""
        q = self.hidden(observation) @ self.beta
        out_dtype = (
            observation.dtype
            if observation.is_floating_point()
            else torch.get_default_dtype()
        )
        return q.to(out_dtype)

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # beta must be what the network computes with: floating, finite, (L, A); a load that fails
        # anywhere restores the whole module (AtomicLoadStateDict)
        check_state_tensor(state_dict, prefix + "beta", self.beta.shape)
        super()._load_from_state_dict(state_dict, prefix, *args)

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, num_actions={self.num_actions}, "
            f"num_hidden={self.num_hidden}"
        )


def find_oselm_net(value_network: nn.Module) -> tuple[OSELMQNet, Any]:
    """The OSELMQNet inside a QValueActor and the tensordict key it reads (the updaters' lookup)."""
    for module in value_network.modules():  # a TensorDictModule wrapping the net (no tensordict import here)
        if isinstance(getattr(module, "module", None), OSELMQNet) and hasattr(module, "in_keys"):
            if len(module.in_keys) != 1:
                raise ValueError(
                    f"OSELMQNet must read a single observation key, got in_keys={module.in_keys}."
                )
            return module.module, module.in_keys[0]
    raise TypeError(
        "OSELMUpdater needs a value network whose Q-values come from an OSELMQNet that reads its "
        "observation straight from the tensordict, e.g. QValueActor(OSELMQNet(...), spec=spec). "
        "Normalise observations with an environment transform (e.g. ObservationNorm) instead of "
        "wrapping the network."
    )
