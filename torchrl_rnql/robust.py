"""Robust RNQL: fitted-Q refits of the closed-form output weights over a replay (docs/robust.md).

- :class:`FittedQUpdater`: keeps every transition it is given; every ``refit_every`` frames it solves
  beta per action by ridge regression over the whole replay, ``sweeps`` times, each sweep with TD(0)
  targets bootstrapped from the previous beta and frozen for that sweep (fitted Q iteration, Ernst et
  al. 2005), from the per-action Gram matrices H_a^T H_a (float64). Between refits it can also take
  recursive least-squares steps from the refit's covariance. It is the ``N = 1`` case of
  :class:`~torchrl_rnql.batched_robust.BatchedFittedQUpdater` over a TorchRL loss's parameters
  (:class:`OneLearnerView`).
- :class:`ScaledOSELMQNet`: an :class:`~torchrl_rnql.OSELMQNet` whose inputs are divided by a fixed
  scale, folded into the random hidden weights (so every consumer of the net sees the same h(s)).
- :data:`ROBUST` (:class:`RobustPreset`): the measured preset, ``make_learner("rnql", ...,
  preset="robust")``; :func:`robust_exploration` its epsilon-greedy schedule.

The hidden layer stays random and fixed and beta stays closed form: nothing is back-propagated.
"""
from __future__ import annotations

import dataclasses
import math
import types
from typing import Any, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import TensorSpec
from torchrl.objectives.value import TD0Estimator
from torchrl.trainers import OptimizationStepper

from torchrl_rnql.batched import BatchedOSELMQNet
from torchrl_rnql.loss import RNQLLoss, action_index, validate_transitions
from torchrl_rnql.modules import OSELMQNet, find_oselm_net
from torchrl_rnql.oselm._atomic import AtomicLoadStateDict, all_or_nothing

__all__ = ["FittedQUpdater", "ROBUST", "RobustPreset", "ScaledOSELMQNet", "robust_exploration", "INPUT_SCALES",
           "OneLearnerView", "check_refit_options", "fitted_q_sweeps", "input_scale_tensor", "next_features",
           "preset_with", "refit_due"]

#: Fixed input scales (each observation entry is divided by it) for a few gymnasium tasks: the range
#: the states that matter span (CartPole: cart position limit, velocity, pole-angle limit, angular
#: velocity; Acrobot: cos/sin are in [-1, 1], the joint speed limits are 4 pi and 9 pi; MountainCar:
#: the position bound 1.2 and the speed bound 0.07).
INPUT_SCALES = {
    "CartPole-v1": (2.4, 3.0, 0.21, 3.0),
    "Acrobot-v1": (1.0, 1.0, 1.0, 1.0, 4 * math.pi, 9 * math.pi),
    "MountainCar-v0": (1.2, 0.07),
}


@dataclasses.dataclass(frozen=True)
class RobustPreset:
    """The values of the robust RNQL preset (measured on CartPole-v1, docs/robust.md).

    ``input_scale=None`` leaves the inputs as they are; pass the task's scale (e.g.
    ``INPUT_SCALES["CartPole-v1"]``) through ``preset_options``, or ``"auto"`` (batched learners) for the
    rule with no per-task constant: each entry is divided by its space bound where the observation
    space bounds it (:func:`~torchrl_rnql.batched_robust.bounds_scale`), otherwise by the largest ``|x|`` of the first frames, those
    of the first refit (docs/robust.md, "Input scales without a table").
    """

    num_hidden: int = 512
    hidden_scale: float = 4.0
    activation: str = "sigmoid"
    input_scale: tuple[float, ...] | str | None = None
    gamma: float = 0.99
    ridge: float = 1.0
    ridge_per_row: float = 0.0
    polyak: float = 1.0
    refit_every: int = 100
    refit_fraction: float = 0.05
    sweeps: int = 3
    rls_between: bool = False
    capacity: int = 100_000
    eps_init: float = 1.0
    eps_end: float = 0.05
    eps_frames: int = 10_000


ROBUST = RobustPreset()
"""The robust preset: L = 512 sigmoid nodes, U[-4, 4] hidden weights, ridge 1, refits with 3
frozen-target sweeps every max(100 frames, 5% of the replay), gamma 0.99, epsilon-greedy 1 -> 0.05
over 10k frames (docs/robust.md)."""


def preset_with(options, preset: "RobustPreset" = ROBUST, *, what: str = "robust-preset") -> "RobustPreset":
    """``preset`` with the fields in ``options`` replaced; an unknown name raises :class:`ValueError`."""
    fields = {f.name for f in dataclasses.fields(preset)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise ValueError(f"unknown {what} fields {unknown}; the preset has {sorted(fields)}")
    return dataclasses.replace(preset, **options)


def input_scale_tensor(input_scale, in_features: int, activation: str) -> torch.Tensor:
    """``input_scale`` as ``in_features`` float64 numbers (ones for ``None``), checked: positive and
    finite, and only for additive nodes, into whose weights it is folded."""
    if activation == "rbf":
        raise ValueError("input_scale is folded into additive nodes: use activation 'sigmoid' or 'tanh'.")
    if isinstance(input_scale, str):
        raise ValueError(f"input_scale {input_scale!r}: the rule 'auto' is the batched learner's "
                         "(make_batched_robust_learner, train_batch, rnql-bench); give numbers here.")
    scale = torch.ones(in_features, dtype=torch.float64) if input_scale is None else \
        torch.as_tensor(input_scale, dtype=torch.float64).flatten()
    if scale.shape != (in_features,) or not bool((torch.isfinite(scale) & (scale > 0)).all()):
        raise ValueError(f"input_scale must be {in_features} positive finite numbers, got {input_scale!r}.")
    return scale


def check_refit_options(*, ridge, refit_every, refit_fraction, sweeps, capacity, ridge_per_row=0.0,
                        polyak=1.0) -> None:
    """Raise :class:`ValueError` naming the first invalid refit option."""
    for name, value, ok, what in (
            ("ridge", ridge, ridge > 0 and math.isfinite(ridge), "a positive finite number"),
            ("ridge_per_row", ridge_per_row, ridge_per_row >= 0 and math.isfinite(ridge_per_row), "a finite number >= 0"),
            ("polyak", polyak, 0 < polyak <= 1, "in (0, 1]"), ("refit_fraction", refit_fraction, 0 <= refit_fraction <= 1, "in [0, 1]")):
        if not ok:
            raise ValueError(f"{name} must be {what}, got {value!r}.")
    for name, value in (("refit_every", refit_every), ("sweeps", sweeps), ("capacity", capacity)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}.")


def refit_due(since, size, refit_every: int, refit_fraction: float):
    """Whether a refit is due: ``since >= max(refit_every, ceil(refit_fraction * size))`` (tensors or ints).

    With ``refit_fraction > 0`` the refits thin out as the replay grows, so their total cost grows
    with the replay size rather than with its square (docs/robust.md).
    """
    if isinstance(size, torch.Tensor):
        return since >= torch.ceil(size.to(torch.float64) * refit_fraction).to(since.dtype).clamp_min(refit_every)
    return since >= max(refit_every, math.ceil(size * refit_fraction))


def next_features(H, obs, next_obs, features):
    """The features of the replay's next observations, ``(n, L)``, from ``H = features(obs)``.

    A transition's next observation is most often the next row's observation (the same episode): those
    rows copy ``H`` of the next row, and only the others (an episode's end, the ring's seam) are
    computed: a contiguous copy instead of a second feature pass (benchmarks/refit_cost.py).
    """
    follows = torch.zeros(H.shape[0], dtype=torch.bool, device=H.device)
    follows[:-1] = (next_obs[:-1] == obs[1:]).all(-1)
    Hn = torch.empty_like(H)
    Hn[:-1] = H[1:]  # one contiguous copy; the rows that do not follow are overwritten
    rest = (~follows).nonzero().flatten()
    Hn[rest] = features(next_obs[rest])
    return Hn


def fitted_q_sweeps(H, Hn, action, reward, cont, gram, ridge: float, beta, sweeps: int, *,
                    ridge_per_row: float = 0.0, polyak: float = 1.0):
    """``sweeps`` fitted-Q sweeps over a replay: the new beta ``(L, A)`` (float64), the factors of ``G_a + lambda I``.

    ``H``, ``Hn``: features of s and s' ``(n, L)``; ``cont``: ``gamma (1 - terminated)``; ``gram``: the
    per-action ``H_a^T H_a`` ``(A, L, L)``; ``beta``: the previous beta. Each sweep freezes ``y = r + cont
    max_a' h(s') beta`` and solves ``beta_a = (G_a + lambda I)^-1 H_a^T y_a`` (Ernst et al. 2005), lambda =
    ridge + ridge_per_row n; ``polyak < 1`` returns ``polyak beta_new + (1 - polyak) beta_prev``."""
    A, L = gram.shape[0], gram.shape[-1]
    eye = torch.eye(L, dtype=torch.float64, device=H.device)
    lam = ridge + ridge_per_row * H.shape[0] if ridge_per_row else ridge
    chol = torch.linalg.cholesky(gram + lam * eye)                   # A x L x L; SPD for lambda > 0
    onehot = torch.nn.functional.one_hot(action, A).to(torch.float64)
    prev = beta
    for _ in range(sweeps):
        y = reward + cont * (Hn @ beta).max(-1).values              # frozen: from the previous beta
        rhs = torch.einsum("nl,na->al", H, onehot * y.unsqueeze(-1)).unsqueeze(-1)  # H_a^T y_a
        beta = torch.cholesky_solve(rhs, chol).squeeze(-1).T        # L x A
    if polyak != 1.0:
        beta = polyak * beta + (1.0 - polyak) * prev
    return beta, chol


def robust_exploration(spec: TensorSpec, preset: RobustPreset = ROBUST, **kwargs):
    """TorchRL's :class:`~torchrl.modules.EGreedyModule` with the preset's schedule (``.step(frames)`` it)."""
    from torchrl.modules import EGreedyModule

    return EGreedyModule(spec, eps_init=preset.eps_init, eps_end=preset.eps_end,
                         annealing_num_steps=preset.eps_frames, **kwargs)


class ScaledOSELMQNet(OSELMQNet):
    """:class:`~torchrl_rnql.OSELMQNet` on inputs divided by a fixed ``input_scale``.

    h(s) = g(W (s / c) + b) = g((W / c) s + b): the scale is folded into the hidden weights once
    (and again after :meth:`reset_parameters`), so the actor, :class:`~torchrl_rnql.OSELMUpdater`,
    :class:`FittedQUpdater` and a greedy evaluation all compute the same features from raw
    observations. ``input_scale`` is kept as a buffer for the record. Other arguments: as
    :class:`~torchrl_rnql.OSELMQNet`.
    """

    def __init__(self, in_features: int, num_actions: int, num_hidden: int, *,
                 input_scale: Sequence[float] | torch.Tensor | None = None, **kwargs: Any) -> None:
        super().__init__(in_features, num_actions, num_hidden, **kwargs)
        scale = input_scale_tensor(input_scale, in_features, kwargs.get("activation", "sigmoid"))
        self.register_buffer("input_scale", scale.to(self.beta.device))
        self._fold()

    def _fold(self) -> None:
        with torch.no_grad():
            self.hidden.weight.div_(self.input_scale.to(self.hidden.weight.dtype))

    def reset_parameters(self) -> None:
        super().reset_parameters()
        self._fold()


class OneLearnerView(BatchedOSELMQNet):
    """An :class:`~torchrl_rnql.OSELMQNet` held by a TorchRL loss, seen as a batch of one learner.

    ``beta`` ``(1, L, A)`` and ``hidden.weight``, ``hidden.bias`` are views of the tensors ``weights()``
    returns (the loss's own parameters, looked up at each use), so what :class:`~torchrl_rnql.batched_robust.BatchedFittedQUpdater`
    writes through them is the loss's: this is how :class:`FittedQUpdater` is
    the ``N = 1`` case of that updater rather than a second implementation.
    """

    def __init__(self, weights, net) -> None:
        nn.Module.__init__(self)
        object.__setattr__(self, "_weights", weights)  # () -> (beta (L, A), weight (L, in), bias (L,))
        self.in_features, self.num_actions, self.num_hidden = net.in_features, net.num_actions, net.num_hidden
        self.num_learners, self.seeds, self.trainable_hidden = 1, [net.hidden.seed], False
        self.activation, self._memo = net.hidden.activation, None

    @property
    def beta(self) -> torch.Tensor:
        return self._weights()[0].unsqueeze(0)

    @property
    def hidden(self):
        _, weight, bias = self._weights()
        return types.SimpleNamespace(weight=weight.unsqueeze(0), bias=bias.unsqueeze(0), activation=self.activation)

    def remember_features(self, observation: torch.Tensor, H: torch.Tensor) -> None:
        """No memo: the loss's actor computes its own features."""


#: The options of :class:`FittedQUpdater` that are its :class:`~torchrl_rnql.batched_robust.BatchedFittedQUpdater`'s.
_CORE_OPTIONS = ("ridge", "refit_every", "refit_fraction", "sweeps", "capacity", "rls_between", "ridge_per_row",
                 "polyak")
#: Its state, the core's of its one learner (``gram[a]``, ``obs[j]``, ...; ``P`` empty without ``rls_between``).
_CORE_STATE = ("obs", "next_obs", "reward", "action", "terminated", "gram", "P")


class FittedQUpdater(AtomicLoadStateDict, nn.Module, OptimizationStepper):
    """Closed-form fitted-Q refits of an :class:`~torchrl_rnql.OSELMQNet`'s beta over a replay.

    The ``N = 1`` case of :class:`~torchrl_rnql.batched_robust.BatchedFittedQUpdater` (its ``core``),
    over the loss's own parameters (:class:`OneLearnerView`): one
    implementation of the refit, the replay and the Gram bookkeeping for one learner and for many.

    ``step(batch)`` takes the transitions of a Collector batch (any batch shape), as
    :class:`~torchrl_rnql.OSELMUpdater` does, and stores them in its own replay (observation,
    action, reward, next observation, terminated; a ring of ``capacity``). Feed it every collected
    batch once: it is its own replay buffer (replaying a sample of a TorchRL buffer into it would
    store those transitions twice). The per-action Gram matrices ``G_a = H_a^T H_a`` (float64) take the
    rows stored since the last refit at the next refit.

    When, after a batch is stored, the frames since the last refit reach
    ``max(refit_every, ceil(refit_fraction * replay size))`` (``refit_fraction = 0``: every ``refit_every``
    frames), ``sweeps`` fitted-Q sweeps (Ernst et al. 2005): the TD(0) targets
    ``y = r + gamma (1 - terminated) max_a' h(s') beta_prev`` from the previous beta (frozen for the
    sweep), then per action the ridge solution ``beta_a = (G_a + ridge I)^-1 H_a^T y_a`` by Cholesky
    (G_a + ridge I is SPD for ridge > 0). Old targets are recomputed at every refit, which plain RLS
    never does (it keeps every stale bootstrapped target forever). gamma is read from the loss's
    TD(0) value estimator (``loss.make_value_estimator(gamma=...)``) at each step. With
    ``rls_between=True``, each transition after the first refit also takes a recursive least-squares
    step on its action's column from P_a = (G_a + ridge I)^-1 (the covariance of the refit, float64,
    SPD), with the target the step computed before it changed anything. With ``loss.delay_value``
    the target copy of beta is set to each refit's beta.

    A batch is validated whole before anything changes (the checks of OSELMUpdater: missing keys,
    shapes, dtypes, devices, NaN/inf observations or rewards, invalid actions, an empty batch):
    :class:`ValueError` names the key and the replay, the Gram matrices and beta stay as they were.
    A step that refits is applied whole or not at all (a non-finite refit raises
    :class:`~torchrl_rnql.errors.DivergenceError`, a ValueError).

    Args:
        loss (RNQLLoss): the loss whose value network holds the OSELMQNet; beta is written there.

    Keyword Args:
        ridge, refit_every, refit_fraction, sweeps, capacity, rls_between, ridge_per_row, polyak: the
            fields of :data:`ROBUST` (its values are the defaults).

    Metrics of :meth:`step` (0-d float64): ``td_loss`` and ``q_values`` of the batch before it is
    absorbed, ``replay_size``, ``num_refits``, ``refit`` (1.0 when this step refitted), ``initialized``.
    """

    def __init__(self, loss: RNQLLoss, *, ridge: float = ROBUST.ridge, refit_every: int = ROBUST.refit_every,
                 sweeps: int = ROBUST.sweeps, capacity: int = ROBUST.capacity, rls_between: bool = ROBUST.rls_between,
                 refit_fraction: float = ROBUST.refit_fraction, ridge_per_row: float = ROBUST.ridge_per_row,
                 polyak: float = ROBUST.polyak) -> None:
        from torchrl_rnql.batched_robust import BatchedFittedQUpdater

        nn.Module.__init__(self)
        if not isinstance(loss, RNQLLoss):
            raise TypeError(f"FittedQUpdater needs an RNQLLoss, got {type(loss).__name__}.")
        object.__setattr__(self, "loss", loss)
        self.net, self.observation_key = find_oselm_net(loss.value_network)
        params = loss.value_network_params
        self._keys = [self._find_param_key(params, p) for p in (self.net.beta, self.net.hidden.weight,
                                                                 self.net.hidden.bias)]
        self.core = BatchedFittedQUpdater(
            OneLearnerView(self._weights, self.net), gamma=ROBUST.gamma, ridge=ridge, refit_every=refit_every,
            refit_fraction=refit_fraction, sweeps=sweeps, capacity=capacity, ridge_per_row=ridge_per_row,
            polyak=polyak, rls_between=rls_between, observation_key=self.observation_key)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("loss", "net"):
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def __getattr__(self, name: str):
        if name in _CORE_OPTIONS:
            return getattr(self.core, name)
        if name in _CORE_STATE:
            value = getattr(self.core, name)
            return value[0] if value.numel() else value
        return super().__getattr__(name)

    @staticmethod
    def _find_param_key(params: TensorDictBase, parameter: torch.Tensor):
        for key, value in params.items(True, True):
            if value is parameter or (value.shape == parameter.shape and value.data_ptr() == parameter.data_ptr()):
                return key
        raise RuntimeError("a weight of the OSELMQNet is not among the loss's value-network parameters.")

    # -- state ----------------------------------------------------------------------------------
    @property
    def replay_size(self) -> int:
        return self.core.replay_size(0)

    @property
    def num_refits(self) -> int:
        return int(self.core.counters[0, 3])

    @property
    def initialized(self) -> bool:
        """Whether beta has been refitted at least once (before that it is the zero prior)."""
        return self.num_refits > 0

    def _weights(self):
        beta, weight, bias = (self.loss.value_network_params.get(k) for k in self._keys)
        state = self.core.gram.device if "core" in self._modules else beta.device  # (core: built from these)
        if not (beta.device == weight.device == bias.device == state):
            raise RuntimeError(f"FittedQUpdater: beta is on {beta.device}, the hidden weights on {weight.device} "
                               f"and the updater's state on {state}: move the loss and the updater "
                               "together (loss.to(device), updater.to(device)).")
        return beta, weight, bias

    def _gamma(self) -> float:
        estimator = self.loss.value_estimator
        if not isinstance(estimator, TD0Estimator):
            raise ValueError(f"FittedQUpdater bootstraps TD(0) targets; the loss's value estimator is "
                             f"{type(estimator).__name__}: call loss.make_value_estimator(gamma=...) (TD0).")
        return float(estimator.gamma)

    def _targets(self) -> list[torch.Tensor]:
        return [self.loss.target_value_network_params.get(self._keys[0])] if self.loss.delay_value else []

    # -- the update -----------------------------------------------------------------------------
    def step(self, trainer_or_batch: Any, sub_batch: TensorDictBase | None = None) -> TensorDict:
        """Store a batch of transitions; refit when it is due. Returns metrics."""
        batch = trainer_or_batch if sub_batch is None else sub_batch
        if not isinstance(batch, TensorDictBase):
            raise TypeError(f"step expects a TensorDict of transitions, got {type(batch).__name__}.")
        batch = batch.unsqueeze(0) if batch.batch_dims == 0 else batch.reshape(-1)
        if batch.shape[0] == 0:
            raise ValueError(f"step got an empty batch (batch size {list(batch.batch_size)}): pass at least one "
                             "transition.")
        beta = self._weights()[0]
        validate_transitions(batch, self.loss, observation_key=self.observation_key,
                             in_features=self.net.in_features, num_actions=self.net.num_actions, device=beta.device)
        self.core.gamma = self._gamma()
        keys, n = self.loss.tensor_keys, batch.shape[0]
        rows = (batch.get(self.observation_key).to(torch.float64), batch.get(("next", self.observation_key)).to(torch.float64),
                action_index(self.loss.action_space, batch.get(keys.action), batch.shape),
                batch.get(("next", keys.reward)).reshape(n).to(torch.float64),
                batch.get(("next", keys.terminated)).reshape(n).to(torch.bool))
        with torch.no_grad():
            out = self.core._update(*(t.unsqueeze(0) for t in rows), None)
            refit = bool(out["refit"][0])
            if refit:
                self._copy_to_targets(beta)
        td, q = out["td_error"][0], out["q_value"][0]
        f64 = dict(dtype=torch.float64, device=self.core.gram.device)
        return TensorDict(td_loss=td.pow(2).mean(), q_values=q.mean(),
                          replay_size=torch.tensor(float(self.replay_size), **f64),
                          num_refits=torch.tensor(float(self.num_refits), **f64),
                          refit=torch.tensor(float(refit), **f64),
                          initialized=torch.tensor(float(self.initialized), **f64))

    def _copy_to_targets(self, beta: torch.Tensor) -> None:
        for target in self._targets():
            target.data.copy_(beta)

    def refit(self) -> None:
        """Refit now, over the replay as it is (e.g. at the end of training)."""
        if self.replay_size == 0:
            raise ValueError("FittedQUpdater.refit: the replay is empty.")
        beta = self._weights()[0]
        self.core.gamma = self._gamma()
        with torch.no_grad(), all_or_nothing(self.core, beta, *self._targets()):
            self.core._refit(0)
            self._copy_to_targets(beta)
