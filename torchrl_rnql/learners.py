"""One factory for the learners every experiment compares: RNQL, BPQL and TorchRL's DQN.

"Choose the network, the loss and the updater by algorithm" lives here once. The showcase of the
swap itself, written inline so a reader sees the three lines that change, is
:mod:`torchrl_rnql.experiments.swap` (``rnql-swap-dqn``).
"""
from __future__ import annotations

import dataclasses
import pickle
from typing import Any, Literal, Mapping

import torch
from torch import nn

from torchrl.data import TensorSpec
from torchrl.modules import MLP, QValueActor
from torchrl.objectives import DQNLoss, LossModule

from torchrl_rnql.defaults import ALGORITHMS, LEARNERS, learner_defaults
from torchrl_rnql.loss import RNQLLoss
from torchrl_rnql.modules import OSELMQNet
from torchrl_rnql.updaters import GradientUpdater, OSELMUpdater, make_bpql

__all__ = ["ALGORITHMS", "Learner", "make_learner"]

_RNQL, _DQN = LEARNERS["rnql"], LEARNERS["dqn"]

Algorithm = Literal["rnql", "bpql", "dqn"]


@dataclasses.dataclass
class Learner:
    """A value network, its Q-value actor, its loss and the updater that trains it.

    Every algorithm trains through the same line, ``learner.updater.step(batch)``.
    """

    algo: str
    net: nn.Module
    actor: QValueActor
    loss: LossModule
    updater: OSELMUpdater | GradientUpdater

    def __deepcopy__(self, memo: dict) -> "Learner":
        """An independent, working clone: ``copy.deepcopy`` through one pickle round trip.

        A plain deep copy breaks the learner: TorchRL's loss keeps its weights in a
        ``TensorDictParams``, whose copy does not share the clone's network parameters, so the
        clone's updates would never reach ``clone.net`` or its actor. Pickle keeps every sharing.
        """
        clone = pickle.loads(pickle.dumps(self, protocol=pickle.HIGHEST_PROTOCOL))
        memo[id(self)] = clone
        return clone

    @property
    def ready(self) -> bool:
        """False while RNQL is still collecting its initial chunk (N0 transitions); True otherwise."""
        return not isinstance(self.updater, OSELMUpdater) or self.updater.initialized


def make_learner(
    algo: Algorithm,
    observation_size: int,
    action_spec: TensorSpec,
    *,
    num_hidden: int | None = None,
    activation: str = _RNQL["activation"],
    hidden_scale: float | None = None,
    seed: int | None = 0,
    gamma: float | None = None,
    delay_value: bool = False,
    init: str = _RNQL["init"],
    init_samples: int = _RNQL["init_samples"],
    alpha: float = _RNQL["alpha"],
    eta: float = _RNQL["eta"],
    forgetting: float = _RNQL["forgetting"],
    max_trace: float | None = _RNQL["max_trace"],
    covariance: str = _RNQL["covariance"],
    chunk_size: int | None = _RNQL["chunk_size"],
    lr: float | None = None,
    dqn_cells: tuple[int, ...] = _DQN["dqn_cells"],
    max_grad_norm: float | None = _DQN["max_grad_norm"],
    in_key: str = "observation",
    device: torch.device | str | None = None,
    preset: str | None = None,
    preset_options: Mapping[str, Any] | None = None,
) -> Learner:
    """Build the learner of ``algo`` for an observation of ``observation_size`` and ``action_spec``.

    * ``"rnql"``: :class:`OSELMQNet` with fixed random hidden weights, :class:`RNQLLoss` and the
      closed-form :class:`OSELMUpdater` (LSQI start, eq. 13; recursive least squares, eq. 15-16).
    * ``"bpql"``: the same network with trainable hidden weights, DQNLoss and plain SGD at ``lr``
      (:func:`make_bpql`), the paper's baseline.
    * ``"dqn"``: TorchRL's DQNLoss on an MLP of ``dqn_cells``, Adam at ``lr``, gradient clipping.

    ``preset="robust"`` (``"rnql"`` only) builds the robust RNQL of docs/robust.md instead: a
    :class:`~torchrl_rnql.robust.ScaledOSELMQNet` and the closed-form fitted-Q
    :class:`~torchrl_rnql.robust.FittedQUpdater`, with the values of
    :data:`~torchrl_rnql.robust.ROBUST` (L = 512, hidden scale 4, ridge 1, a refit
    with 3 sweeps every max(100 frames, 5% of the replay), gamma 0.99); ``preset_options`` overrides fields of the preset (e.g.
    ``{"input_scale": INPUT_SCALES["CartPole-v1"]}``), and ``num_hidden``, ``hidden_scale`` and
    ``gamma`` override it when given. Explore with :func:`~torchrl_rnql.robust.robust_exploration`.
    ``preset=None`` (the default) is the paper's RNQL. ``num_hidden``, ``hidden_scale``, ``gamma``
    and ``lr`` left at ``None`` take ``algo``'s value in :data:`torchrl_rnql.defaults.LEARNERS` (the
    one table of defaults: L = 50, hidden scale 1, gamma 0.9; lr 0.1 for BPQL, 1e-3 for DQN).

    ``delay_value=False`` (the default here) bootstraps from the online network, as the paper does;
    ``True`` keeps a target copy (update it with :class:`~torchrl.objectives.HardUpdate`).
    The value estimator is TD(0) with ``gamma``. Options that do not apply to ``algo`` are ignored.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from torchrl_rnql import make_learner
        >>> learner = make_learner("rnql", 5, Categorical(5), num_hidden=20, init_samples=30)
        >>> type(learner.loss).__name__, type(learner.updater).__name__, learner.ready
        ('RNQLLoss', 'OSELMUpdater', False)
        >>> make_learner("bpql", 5, Categorical(5)).updater.optimizer.param_groups[0]["lr"]
        0.05
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    if preset is not None:
        if preset != "robust" or algo != "rnql":
            raise ValueError(f"preset must be None or 'robust' (with algo='rnql'), got preset={preset!r}, algo={algo!r}")
        return _robust_learner(observation_size, action_spec, dict(preset_options or {}), num_hidden=num_hidden,
                               hidden_scale=hidden_scale, gamma=gamma, activation=activation, seed=seed,
                               delay_value=delay_value, in_key=in_key, device=device)
    table = learner_defaults(algo)
    num_hidden = table.get("num_hidden") if num_hidden is None else num_hidden
    hidden_scale = table.get("hidden_scale") if hidden_scale is None else hidden_scale
    gamma = table["gamma"] if gamma is None else gamma
    lr = table.get("lr") if lr is None else lr
    num_actions = int(action_spec.space.n)
    if algo == "dqn":
        net = MLP(in_features=observation_size, out_features=num_actions, num_cells=list(dqn_cells), device=device)
    else:
        net = OSELMQNet(observation_size, num_actions, num_hidden, activation=activation, seed=seed,
                        trainable_hidden=algo == "bpql", hidden_scale=hidden_scale, device=device)
    actor = QValueActor(net, spec=action_spec, in_keys=[in_key])
    if algo == "rnql":
        loss = RNQLLoss(actor, delay_value=delay_value, action_space=action_spec)
        updater = OSELMUpdater(loss, init=init, init_samples=init_samples, alpha=alpha, eta=eta,
                               forgetting=forgetting, max_trace=max_trace, chunk_size=chunk_size,
                               covariance=covariance)
    elif algo == "bpql":
        loss, updater = make_bpql(actor, lr=lr, action_space=action_spec)
    else:
        loss = DQNLoss(actor, delay_value=delay_value, action_space=action_spec)
        updater = GradientUpdater(loss, torch.optim.Adam(loss.parameters(), lr=lr), max_grad_norm=max_grad_norm)
    loss.make_value_estimator(gamma=gamma)
    return Learner(algo=algo, net=net, actor=actor, loss=loss, updater=updater)


def _robust_learner(observation_size: int, action_spec: TensorSpec, options: dict, *, activation: str, seed,
                    delay_value: bool, in_key: str, device, **given) -> Learner:
    """The ``preset="robust"`` learner of :func:`make_learner` (docs/robust.md)."""
    from torchrl_rnql.robust import FittedQUpdater, ScaledOSELMQNet, preset_with

    preset_with(options, what="preset_options")  # the user's names checked before the overrides join them
    options.update({k: v for k, v in given.items() if v is not None})
    if activation != "sigmoid":
        options.setdefault("activation", activation)
    p = preset_with(options)
    net = ScaledOSELMQNet(observation_size, int(action_spec.space.n), p.num_hidden, activation=p.activation,
                          seed=seed, hidden_scale=p.hidden_scale, input_scale=p.input_scale, device=device)
    actor = QValueActor(net, spec=action_spec, in_keys=[in_key])
    loss = RNQLLoss(actor, delay_value=delay_value, action_space=action_spec)
    updater = FittedQUpdater(loss, ridge=p.ridge, refit_every=p.refit_every, sweeps=p.sweeps, capacity=p.capacity,
                             rls_between=p.rls_between, refit_fraction=p.refit_fraction,
                             ridge_per_row=p.ridge_per_row, polyak=p.polyak)
    loss.make_value_estimator(gamma=p.gamma)
    return Learner(algo="rnql", net=net, actor=actor, loss=loss, updater=updater)
