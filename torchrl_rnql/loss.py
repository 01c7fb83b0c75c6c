"""The TD loss of random neural Q-learning (paper eq. 14), a drop-in for TorchRL's ``DQNLoss``."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey, unravel_key
from torch import nn

from torchrl.data.tensor_specs import TensorSpec
from torchrl.envs.utils import step_mdp
from torchrl.modules.tensordict_module.actors import QValueActor
from torchrl.objectives import DQNLoss
from torchrl.objectives.utils import distance_loss

__all__ = ["RNQLLoss", "action_index", "validate_transitions"]


def action_index(action_space: str, action: torch.Tensor, batch_shape: torch.Size) -> torch.Tensor:
    """The index of the taken action, shape ``batch_shape`` (int64).

    A one-hot action is read as its first maximal entry, which is what a TorchRL ``OneHot`` spec
    sends to the environment (``to_numpy`` is an argmax); a greedy :class:`QValueModule` writes a
    multi-hot action on exact ties, and the transition then belongs to that first action.
    """
    if action_space == "categorical":
        return action.reshape(batch_shape).to(torch.long)
    return action.to(torch.long).argmax(-1).reshape(batch_shape)


def validate_transitions(
    td: TensorDictBase,
    loss: DQNLoss,
    *,
    observation_key: NestedKey,
    in_features: int,
    num_actions: int,
    device: torch.device | None = None,
) -> None:
    """Raise ValueError naming the key if ``td`` (batch shape ``(n,)``) is not valid transitions.

    Checks, under ``loss``'s keys: the observation and next observation (finite, floating,
    ``in_features`` wide), the next reward (finite, floating), the next ``done`` and ``terminated``
    flags (booleans, or 0/1 integers) and the action (an index in ``[0, num_actions)``, or a 0/1
    one-hot row with at least one 1); with ``device``, that each of them is there.
    :class:`~torchrl_rnql.OSELMUpdater` runs it on a whole batch before it changes anything.
    """
    keys = loss.tensor_keys
    batch = td.shape

    def get(key):
        value = td.get(key, None)
        if value is None:
            raise ValueError(f"{key!r}: missing from the batch.")
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"{key!r}: expected a tensor, got {type(value).__name__}.")
        if device is not None and value.device != device:
            raise ValueError(f"{key!r}: on {value.device}, but the weights are on {device}: move the batch.")
        return value

    def check_shape(key, value, allowed):
        if tuple(value.shape) not in allowed:
            raise ValueError(
                f"{key!r}: expected shape {' or '.join(str(a) for a in allowed)}, got {tuple(value.shape)}."
            )

    for key in (observation_key, unravel_key(("next", observation_key))):
        value = get(key)
        check_shape(key, value, [(*batch, in_features)])
        if not value.is_floating_point():
            raise ValueError(f"{key!r}: expected a floating dtype, got {value.dtype}.")
        if not torch.isfinite(value).all():
            raise ValueError(f"{key!r}: contains NaN or inf.")

    reward_key = unravel_key(("next", keys.reward))
    reward = get(reward_key)
    check_shape(reward_key, reward, [(*batch, 1), tuple(batch)])
    if not reward.is_floating_point():
        raise ValueError(f"{reward_key!r}: expected a floating dtype, got {reward.dtype}.")
    if not torch.isfinite(reward).all():
        raise ValueError(f"{reward_key!r}: contains NaN or inf.")

    for name in (keys.done, keys.terminated):
        flag_key = unravel_key(("next", name))
        flag = get(flag_key)
        check_shape(flag_key, flag, [(*batch, 1), tuple(batch)])
        if flag.dtype != torch.bool and not (
            flag.dtype in (torch.uint8, torch.int32, torch.int64)
            and bool(((flag == 0) | (flag == 1)).all())
        ):
            raise ValueError(f"{flag_key!r}: expected booleans, got dtype {flag.dtype}.")

    action = get(keys.action)
    if loss.action_space == "categorical":
        check_shape(keys.action, action, [tuple(batch), (*batch, 1)])
        if action.is_floating_point() or action.is_complex() or action.dtype == torch.bool:
            raise ValueError(f"{keys.action!r}: expected an integer index, got dtype {action.dtype}.")
        if bool(((action < 0) | (action >= num_actions)).any()):
            raise ValueError(f"{keys.action!r}: action indices must lie in [0, {num_actions}).")
    else:
        check_shape(keys.action, action, [(*batch, num_actions)])
        valid = ((action == 0) | (action == 1)).all() and (action.sum(-1) >= 1).all()
        if not bool(valid):
            raise ValueError(f"{keys.action!r}: one-hot actions must be 0/1 with at least one 1 per row.")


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
    of the input tensordict, for :class:`~torchrl.data.PrioritizedSampler`. Before it writes
    anything it checks the batch: a key it reads that is missing, a NaN or inf in the reward or the
    (next) observations, or a TD error that comes out NaN or inf raises :class:`ValueError` naming
    the key, and the tensordict is left as it was (a NaN priority would poison the replay buffer).

    It accepts every argument of ``DQNLoss`` with ``DQNLoss``'s defaults, so swapping the class name
    is enough. The Q-value network may be any network ``DQNLoss`` accepts (an MLP too): only
    :class:`OSELMUpdater` needs an :class:`~torchrl_rnql.OSELMQNet`. What RNQL cannot do raises
    ``ValueError``: a ``loss_function`` other than ``"l2"`` (the closed-form update of eq. 15-16 is
    least squares) and an action space other than one-hot or categorical (eq. 14 updates the
    Q-value of one taken action).

    Args:
        value_network (QValueActor or nn.Module): the Q-value operator, e.g.
            ``QValueActor(OSELMQNet(...), spec=action_spec)``; a plain ``nn.Module`` is wrapped in a
            ``QValueActor`` as ``DQNLoss`` does.

    Keyword Args:
        loss_function (str, optional): must be ``"l2"`` (the default), the squared TD error of eq. 14.
        delay_value (bool, optional): keep a target copy of the parameters, updated with
            :class:`~torchrl.objectives.HardUpdate` / :class:`~torchrl.objectives.SoftUpdate`.
            Defaults to ``True``, as for ``DQNLoss``. The paper bootstraps from the online network:
            pass ``delay_value=False`` for its setting. With ``True`` and no target updater the
            target stays at the initial weights (TorchRL warns about it).
        double_dqn (bool, optional): Double-DQN targets (needs ``delay_value=True``). Defaults to
            ``False``.
        gamma (float, optional): not accepted (``TypeError``), as in ``DQNLoss``: pass it to
            :meth:`make_value_estimator`.
        action_space (str or TensorSpec, optional): ``"one-hot"`` or ``"categorical"`` (or the spec);
            read from the value network when omitted.
        priority_key (NestedKey, optional): deprecated: passing it raises ``RuntimeError``, as in
            ``DQNLoss``; use ``set_keys(priority=...)`` (the key defaults to ``"td_error"``).
        reduction (str, optional): ``"none"``, ``"mean"`` or ``"sum"``. Defaults to ``"mean"``.
        use_prioritized_weights (bool or "auto", optional): weight the loss by the
            ``priority_weight`` entry of the batch (``"auto"``: when it is present). Defaults to
            ``"auto"``.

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
        >>> loss = RNQLLoss(actor, delay_value=False)  # the paper: bootstrap from the online network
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
        loss_function: str | None = "l2",
        delay_value: bool = True,
        double_dqn: bool = False,
        gamma: float | None = None,
        action_space: str | TensorSpec | None = None,
        priority_key: str | None = None,
        reduction: str | None = None,
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        if loss_function != "l2":
            raise ValueError(
                f"RNQLLoss supports only loss_function='l2' (its closed-form update is least squares, "
                f"eq. 15-16), got {loss_function!r}; use DQNLoss for other TD losses."
            )
        if reduction not in (None, "none", "mean", "sum"):
            raise ValueError(f"reduction must be None, 'none', 'mean' or 'sum', got {reduction!r}.")
        super().__init__(
            value_network,
            loss_function=loss_function,
            delay_value=delay_value,
            double_dqn=double_dqn,
            gamma=gamma,
            action_space=action_space,
            priority_key=priority_key,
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

    def _check_batch(self, tensordict: TensorDictBase) -> None:
        """Raise ValueError naming the key if an entry :meth:`forward` reads is missing or not finite."""
        keys = self.tensor_keys
        observed = [unravel_key(k) for k in self.value_network.in_keys]
        nexts = [unravel_key(("next", k)) for k in observed]
        reward = unravel_key(("next", keys.reward))
        flags = [unravel_key(("next", keys.done)), unravel_key(("next", keys.terminated))]
        for key in [*observed, keys.action, reward, *nexts, *flags]:
            value = tensordict.get(key, None)
            if value is None:
                raise ValueError(f"{key!r}: missing from the batch (RNQLLoss reads it).")
            if key in (reward, *observed, *nexts) and isinstance(value, torch.Tensor) and (
                value.is_floating_point() and not bool(torch.isfinite(value).all())
            ):
                raise ValueError(f"{key!r}: contains NaN or inf; nothing was written into the batch.")

    @dispatch
    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """The detached squared TD error of the taken actions; writes ``td_error`` into ``tensordict``.

        Raises ``ValueError`` naming the key, before anything is written, for a missing key, a
        non-finite reward or observation, or a non-finite TD error.
        """
        self._check_batch(tensordict)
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
        if not bool(torch.isfinite(priority).all()):
            raise ValueError(
                f"{self.tensor_keys.priority!r}: the TD error is NaN or inf (the Q-values or the targets of "
                "the batch are not finite); nothing was written into the batch."
            )
        if tensordict.device is not None:
            priority = priority.to(tensordict.device)
        tensordict.set(self.tensor_keys.priority, priority, inplace=True)

        loss = distance_loss(pred, target, self.loss_function)
        loss = self._reduce_loss(
            loss,
            tensordict=tensordict,
            weights=self._maybe_get_priority_weight(tensordict),
        )
        td_out = TensorDict(loss=loss)
        self._clear_weakrefs(
            tensordict, td_out, "value_network_params", "target_value_network_params"
        )
        return td_out


