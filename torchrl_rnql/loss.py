"""The TD loss of random neural Q-learning (paper eq. 14), a drop-in for TorchRL's ``DQNLoss``."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from torch import nn

from torchrl.data.tensor_specs import TensorSpec
from torchrl.envs.utils import step_mdp
from torchrl.modules.tensordict_module.actors import QValueActor
from torchrl.objectives import DQNLoss
from torchrl.objectives.utils import distance_loss

__all__ = ["RNQLLoss", "action_index"]


def action_index(action_space: str, action: torch.Tensor, batch_shape: torch.Size) -> torch.Tensor:
    """The index of the taken action, shape ``batch_shape`` (int64).

    A one-hot action is read as its first maximal entry, which is what a TorchRL ``OneHot`` spec
    sends to the environment (``to_numpy`` is an argmax); a greedy :class:`QValueModule` writes a
    multi-hot action on exact ties, and the transition then belongs to that first action.
    """
    if action_space == "categorical":
        return action.reshape(batch_shape).to(torch.long)
    return action.to(torch.long).argmax(-1).reshape(batch_shape)


class RNQLLoss(DQNLoss):
    """TD loss of random neural Q-learning (eq. 14), for logging and prioritized replay.

    RNQL does not descend a gradient: :class:`OSELMUpdater` writes the output weights in closed form.
    This loss evaluates the same quantity as :class:`torchrl.objectives.DQNLoss` (the squared TD error
    of the taken action) with the same tensordict keys, the same :meth:`set_keys` (nested keys
    included) and the same :meth:`make_value_estimator` (TD0 by default:
    ``r + gamma * (1 - terminated) * max_a' Q_target(s', a')``; a truncated transition bootstraps).
    It also serves the updater its targets (:meth:`value_target`).

    :meth:`forward` changes no parameter or state: it returns a detached ``loss`` and, exactly like
    ``DQNLoss``, writes the per-sample squared TD error under the ``priority`` key (``"td_error"``)
    of the input tensordict, for :class:`~torchrl.data.PrioritizedSampler`.

    Args:
        value_network (QValueActor or nn.Module): the Q-value operator, normally
            ``QValueActor(OSELMQNet(...), spec=action_spec)``.

    Keyword Args:
        delay_value (bool): keep a target copy of the parameters (update it with
            :class:`~torchrl.objectives.HardUpdate` / :class:`~torchrl.objectives.SoftUpdate`).
            Defaults to ``False``: the paper bootstraps from the online network.
        double_dqn (bool): Double-DQN targets (needs ``delay_value=True``). Defaults to ``False``.
        action_space (str or TensorSpec, optional): ``"one-hot"`` or ``"categorical"`` (or the spec);
            read from the value network when omitted.
        reduction (str, optional): ``"mean"`` (default), ``"sum"`` or ``"none"``.
        use_prioritized_weights (bool or "auto"): weight the loss by ``priority_weight`` when present.

    Reference: J. Yang, Y. Shi, H.-J. Rong, "Random neural Q-learning for obstacle avoidance of a
    mobile robot in unknown environments", Advances in Mechanical Engineering 8(7), 2016.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import OneHot
        >>> from torchrl.modules import QValueActor
        >>> from torchrl_rnql import OSELMQNet, RNQLLoss
        >>> spec = OneHot(3)
        >>> actor = QValueActor(OSELMQNet(4, 3, 32, seed=0), spec=spec, in_keys=["observation"])
        >>> loss = RNQLLoss(actor)
        >>> loss.make_value_estimator(gamma=0.9)
        >>> data = TensorDict({
        ...     "observation": torch.randn(10, 4),
        ...     "action": spec.rand((10,)),
        ...     ("next", "observation"): torch.randn(10, 4),
        ...     ("next", "done"): torch.zeros(10, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(10, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.ones(10, 1),
        ... }, [10])
        >>> loss(data)["loss"]  # beta = 0: every TD error is the reward
        tensor(1.)
        >>> data["td_error"].shape
        torch.Size([10, 1])
    """

    def __init__(
        self,
        value_network: QValueActor | nn.Module,
        *,
        delay_value: bool = False,
        double_dqn: bool = False,
        action_space: str | TensorSpec | None = None,
        reduction: str | None = None,
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        super().__init__(
            value_network,
            loss_function="l2",
            delay_value=delay_value,
            double_dqn=double_dqn,
            action_space=action_space,
            reduction=reduction,
            use_prioritized_weights=use_prioritized_weights,
        )
        if self.action_space not in ("one_hot", "categorical"):
            raise ValueError(
                f"RNQLLoss supports one-hot and categorical actions, got {self.action_space!r}."
            )

    @torch.no_grad()
    def value_target(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The bootstrapped target of eq. 14, shape ``tensordict.shape``.

        With TD0: ``r + gamma * max_a' Q(s', a')`` (target parameters when ``delay_value``), and ``r``
        where ``("next", "terminated")`` is set; ``done`` without ``terminated`` (truncation)
        bootstraps. Another estimator set with :meth:`make_value_estimator` is used as is.
        """
        td_copy = tensordict.clone(False)
        next_value = None
        if self.double_dqn:
            step_td = step_mdp(td_copy, keep_other=False)
            step_td_copy = step_td.clone(False)
            with self.value_network_params.data.to_module(
                self.value_network, preserve_module_state=False
            ):
                self.value_network(step_td)
            next_action = step_td.get(self.tensor_keys.action)
            with self.target_value_network_params.to_module(
                self.value_network, preserve_module_state=False
            ):
                self.value_network(step_td_copy)
            next_pred = step_td_copy.get(self.tensor_keys.action_value)
            index = action_index(self.action_space, next_action, step_td.shape)
            next_value = next_pred.gather(-1, index.unsqueeze(-1))
        target = self.value_estimator.value_estimate(
            td_copy,
            target_params=self.target_value_network_params,
            next_value=next_value,
        )
        return target.reshape(tensordict.shape)

    @dispatch
    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """The detached squared TD error of the taken actions; writes ``td_error`` into ``tensordict``."""
        td_copy = tensordict.clone(False)
        with self.value_network_params.to_module(
            self.value_network, preserve_module_state=False
        ):
            self.value_network(td_copy)
        action_value = td_copy.get(self.tensor_keys.action_value)
        action = tensordict.get(self.tensor_keys.action)
        index = action_index(self.action_space, action, tensordict.shape)
        pred = action_value.gather(-1, index.unsqueeze(-1)).squeeze(-1)
        target = self.value_target(tensordict).to(pred.dtype)

        priority = (pred - target).pow(2).unsqueeze(-1)
        if tensordict.device is not None:
            priority = priority.to(tensordict.device)
        tensordict.set(self.tensor_keys.priority, priority, inplace=True)

        loss = distance_loss(pred, target, "l2")
        loss = self._reduce_loss(
            loss,
            tensordict=tensordict,
            weights=self._maybe_get_priority_weight(tensordict),
        )
        return TensorDict(loss=loss)


