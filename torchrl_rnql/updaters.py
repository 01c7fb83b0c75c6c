"""Updaters: one ``step(batch) -> metrics`` for every learner.

- :class:`OSELMUpdater`: the closed-form update of RNQL's output weights: the initialisation phase
  (LSQI, eq. 13, or the original OS-ELM start) and the recursive least-squares phase (eq. 15-16),
  one transition or one chunk at a time.
- :class:`GradientUpdater` and :func:`make_bpql`: the same interface for gradient learners, so that a
  pipeline switches between DQN, BPQL and RNQL by its network, loss and update lines only.
"""
from __future__ import annotations

import contextlib
import warnings
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl.data.tensor_specs import TensorSpec
from torchrl.modules.tensordict_module.actors import QValueActor
from torchrl.objectives import DQNLoss
from torchrl.trainers import OptimizationStepper

from torchrl_rnql.defaults import LEARNERS
from torchrl_rnql.errors import DivergenceError, all_finite, divergence_message, refuse_non_finite
from torchrl_rnql.loss import RNQLLoss, action_index, validate_transitions
from torchrl_rnql.modules import find_oselm_net
from torchrl_rnql.oselm import PerActionRLS, RecursiveLeastSquares
from torchrl_rnql.oselm._atomic import AtomicLoadStateDict, all_or_nothing
from torchrl_rnql.oselm._checks import check_state_tensor
from torchrl_rnql.oselm._dtype import KeepBufferDtypes
from torchrl_rnql.oselm.hidden import hidden_features

__all__ = ["DivergenceError", "OSELMUpdater", "GradientUpdater", "make_bpql"]
_RNQL, _BPQL = LEARNERS["rnql"], LEARNERS["bpql"]


class OSELMUpdater(AtomicLoadStateDict, KeepBufferDtypes, nn.Module, OptimizationStepper):
    """Closed-form update of the output weights beta of an :class:`OSELMQNet` (RNQL).

    Two phases (eq. 13 and 15-16; docs/torchrl.md):

    1. **Initialisation.** The first ``init_samples`` (N0) transitions are only stored, as hidden
       outputs H0 (N0 x L) and targets T0 (N0 x m) with ``T0[j, a_j] = r_j`` and 0 elsewhere (a zero
       Q prior, so the one-step target is the reward). Then beta0 and P0 are set once:
       ``init="lsqi"`` solves min ||H0 beta - T0|| s.t. ||beta|| <= alpha (eq. 13),
       P0 = (H0^T H0 + lam I)^-1; ``init="original"`` is the original OS-ELM start (pseudo-inverse;
       for N0 < L see ``RecursiveLeastSquares.initialize``). The caller explores with random actions meanwhile.
    2. **Sequential.** For each transition, the TD error delta = y - Q(s, a) with y the loss's
       :meth:`RNQLLoss.value_target`, the target row is Q(s, .) with its taken-action entry replaced
       by Q(s, a) + eta * delta (eq. 14; untaken actions get zero error), and P and beta follow the
       recursive least-squares update of eq. 15-16 (a chunk of k rows at once by Woodbury).

    A batch is validated whole before any state changes: a missing key, a wrong shape, dtype or
    device, a non-finite observation, next observation or reward, an invalid action or an empty
    batch raises :class:`ValueError` naming the key, and beta, P and the counters stay as they were.
    A step of several recursive updates (chunks, or the end of phase 1 and the first updates) is
    applied whole or not at all, and a :meth:`load_state_dict` that fails changes nothing.

    ``step`` accepts any batch shape: a ``[1]`` batch from a ``Collector(frames_per_batch=1)`` (the
    paper's online regime) or a replay-buffer sample (a chunk). It is also a
    :class:`torchrl.trainers.OptimizationStepper`: ``Trainer(optimizer=None,
    optimization_stepper=updater, ...)`` calls ``step(trainer, sub_batch)``.

    Its ``state_dict`` holds P, the phase, the counters and the stored initial chunk; beta lives in
    the loss (and the network). The loss is referenced, not owned: save ``loss.state_dict()`` too,
    and move both: ``loss.to(device)`` moves beta and the hidden weights (the updater reads them from
    ``loss.value_network_params``, as the loss evaluates them), ``updater.to(device)`` moves P and
    H0, T0; ``step`` raises ``RuntimeError`` while they are apart. Casts (``.float()``) leave P,
    H0 and T0 in float64; beta may be cast with the loss: the update is computed in float64 anyway.

    Args:
        loss (RNQLLoss): the loss whose value network holds the :class:`OSELMQNet`.

    Keyword Args:
        init (str): ``"lsqi"`` (the paper's proposal) or ``"original"`` (OS-ELM; the ablation).
        init_samples (int): N0, the number of transitions of the initialisation phase. Defaults to 100.
        alpha (float): the norm bound of LSQI (eq. 13). It must be small enough to make the constraint
            active, or LSQI equals the original start. Defaults to 1.0.
        eta (float): the learning rate of eq. 14, in (0, 1]. Defaults to 1.0.
        forgetting (float): the RLS forgetting factor in (0, 1]; 1.0 never forgets (the paper).
        max_trace (float, optional): the level of regularised forgetting
            (:class:`~torchrl_rnql.oselm.RecursiveLeastSquares`): forgetting decays P^-1 toward
            ``(L / max_trace) I``, so a direction no sample excites settles near the variance
            ``max_trace / L`` instead of winding up; forgetting never pauses. ``None``:
            ``1e4 trace(P0)``.
        covariance (str): ``"shared"`` (one P for the whole beta, plain OS-ELM, as the paper states it) or
            ``"per_action"`` (the default; :class:`~torchrl_rnql.oselm.PerActionRLS`: one P per action,
            updated only by that action's samples; all start from the same P0). With a shared P every sample shrinks P for every action, so
            an action's column learns at the rate of the total sample count, not its own.
        chunk_size (int, optional): rows per recursive update. ``1`` (the default, the paper's online
            update) updates transition by transition, recomputing each target from the latest weights;
            ``None`` updates a whole batch as one chunk (its targets from the weights before the chunk),
            which is what a replay batch wants. (Defaults: :data:`torchrl_rnql.defaults.LEARNERS`.)

    Metrics returned by :meth:`step` (0-d float64 tensors): ``td_loss`` (mean squared TD error of
    the batch before the update), ``q_values`` (mean Q(s, a) before the update), ``lsqi_lambda``
    (the Lagrange multiplier of the LSQI start, 0 while inactive or not yet initialised),
    ``trace_P`` (with ``covariance="per_action"``: the mean over the actions' P), ``initialized``
    (1.0 once beta0 is set), ``init_progress`` (fraction of N0 stored) and ``num_updates``
    (transitions absorbed by the sequential phase, all actions together).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from torchrl.modules import QValueActor
        >>> from torchrl_rnql import OSELMQNet, OSELMUpdater, RNQLLoss
        >>> spec = Categorical(2)
        >>> actor = QValueActor(OSELMQNet(3, 2, 16, seed=0), spec=spec, in_keys=["observation"])
        >>> loss = RNQLLoss(actor, delay_value=False)  # the paper: bootstrap from the online network
        >>> loss.make_value_estimator(gamma=0.9)
        >>> updater = OSELMUpdater(loss, init_samples=8, alpha=0.5)
        >>> def batch(n):
        ...     return TensorDict({
        ...         "observation": torch.rand(n, 3), "action": spec.rand((n,)),
        ...         ("next", "observation"): torch.rand(n, 3),
        ...         ("next", "reward"): torch.rand(n, 1),
        ...         ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ...         ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ...     }, [n])
        >>> updater.step(batch(8))["initialized"].item()
        1.0
        >>> sorted(updater.step(batch(1)).keys())
        ['init_progress', 'initialized', 'lsqi_lambda', 'num_updates', 'q_values', 'td_loss', 'trace_P']
    """

    def __init__(self, loss: RNQLLoss, *, init: str = _RNQL["init"], init_samples: int = _RNQL["init_samples"],
                 alpha: float = _RNQL["alpha"], eta: float = _RNQL["eta"], forgetting: float = _RNQL["forgetting"],
                 max_trace: float | None = _RNQL["max_trace"], chunk_size: int | None = _RNQL["chunk_size"],
                 covariance: str = _RNQL["covariance"]) -> None:
        nn.Module.__init__(self)
        if init not in ("lsqi", "original"):
            raise ValueError(f"init must be 'lsqi' or 'original', got {init!r}.")
        if init_samples < 1:
            raise ValueError(f"init_samples must be >= 1, got {init_samples}.")
        if not 0 < eta <= 1:
            raise ValueError(f"eta must be in (0, 1], got {eta}.")
        if init == "lsqi" and not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha}.")
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"chunk_size must be None or >= 1, got {chunk_size}.")
        if not isinstance(loss, RNQLLoss):
            raise TypeError(f"OSELMUpdater needs an RNQLLoss, got {type(loss).__name__}.")
        # The loss is referenced, not registered: its parameters are checkpointed by the loss itself
        # (and by a Trainer's "loss_module" entry), never twice.
        object.__setattr__(self, "loss", loss)
        self.net, self.observation_key = find_oselm_net(loss.value_network)
        self.init = init
        self.init_samples = int(init_samples)
        self.alpha = float(alpha)
        self.eta = float(eta)
        self.chunk_size = chunk_size
        num_hidden, num_actions = self.net.beta.shape
        device = self.net.beta.device
        if covariance not in ("shared", "per_action"):
            raise ValueError(f"covariance must be 'shared' or 'per_action', got {covariance!r}.")
        self.covariance = covariance
        # The covariance is the math core's business: one P (plain OS-ELM) or one P per action.
        options = dict(forgetting=forgetting, max_trace=max_trace, device=device)
        if covariance == "per_action":
            self.rls = PerActionRLS(num_actions, num_hidden, **options)
        else:
            self.rls = RecursiveLeastSquares(num_hidden, **options)
        f64 = dict(dtype=torch.float64, device=device)
        self.register_buffer("init_features", torch.zeros(self.init_samples, num_hidden, **f64))
        self.register_buffer("init_targets", torch.zeros(self.init_samples, num_actions, **f64))
        self.register_buffer("init_count", torch.zeros((), dtype=torch.int64, device=device))
        params = loss.value_network_params
        self._beta_key = self._find_param_key(params, self.net.beta)
        self._weight_key = self._find_param_key(params, self.net.hidden.weight)
        self._bias_key = self._find_param_key(params, self.net.hidden.bias)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("loss", "net"):
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    _keep_dtype_buffers = ("init_features", "init_targets")

    @staticmethod
    def _find_param_key(params: TensorDictBase, parameter: torch.Tensor) -> NestedKey:
        for key, value in params.items(True, True):
            if value is parameter or (
                value.shape == parameter.shape and value.data_ptr() == parameter.data_ptr()
            ):
                return key
        raise RuntimeError("a weight of the OSELMQNet is not among the loss's value-network parameters.")

    def _weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(beta, hidden weight, hidden bias)`` as the loss holds them; ``RuntimeError`` if misplaced."""
        params = self.loss.value_network_params
        beta, weight, bias = (params.get(k) for k in (self._beta_key, self._weight_key, self._bias_key))
        if not (beta.device == weight.device == bias.device):
            raise RuntimeError(
                f"OSELMUpdater: the loss holds beta on {beta.device} but the hidden weights on "
                f"{weight.device} (a TorchRL loss keeps its own copy of the network's buffers, which "
                "moving the network leaves behind): move the loss too, with loss.to(device)."
            )
        if beta.device != self.init_features.device:
            raise RuntimeError(
                f"OSELMUpdater: the loss is on {beta.device} but the updater's state (P, H0, T0) is "
                f"on {self.init_features.device}: move both, e.g. updater.to({str(beta.device)!r})."
            )
        return beta, weight, bias

    @property
    def initialized(self) -> bool:
        """Whether the initialisation phase is over (beta0 and P0 set)."""
        return self.rls.initialized

    @property
    def init_progress(self) -> float:
        """Fraction of the N0 initial transitions collected so far (1.0 once initialised)."""
        return 1.0 if self.initialized else int(self.init_count) / self.init_samples

    @property
    def num_updates(self) -> int:
        """Transitions absorbed by the sequential phase (all actions together)."""
        return self.rls.num_updates

    # -- validation -------------------------------------------------------------------------------
    def _validate(self, td: TensorDictBase, device: torch.device) -> None:
        """Raise ValueError naming the key if ``td`` is not a batch of valid transitions on ``device``."""
        validate_transitions(td, self.loss, observation_key=self.observation_key, in_features=self.net.in_features,
                             num_actions=self.net.num_actions, device=device)

    # -- the update ------------------------------------------------------------------------------
    def step(self, trainer_or_batch: Any, sub_batch: TensorDictBase | None = None) -> TensorDict:
        """Absorb a batch of transitions; return the metrics (see the class docstring).

        Call it as ``step(batch)``, or as a Trainer does: ``step(trainer, sub_batch)``.
        """
        batch = trainer_or_batch if sub_batch is None else sub_batch
        if not isinstance(batch, TensorDictBase):
            raise TypeError(f"step expects a TensorDict of transitions, got {type(batch).__name__}.")
        if batch.batch_dims == 0:
            batch = batch.unsqueeze(0)
        elif batch.batch_dims > 1:
            batch = batch.reshape(-1)
        if batch.shape[0] == 0:
            raise ValueError(f"step got an empty batch (batch size {list(batch.batch_size)}): there is no "
                             "transition to learn from; pass at least one.")
        weights = self._weights()
        self._validate(batch, weights[0].device)

        f64 = dict(dtype=torch.float64, device=weights[0].device)
        with torch.no_grad():
            n = batch.shape[0]
            start = min(n, self.init_samples - int(self.init_count)) if not self.initialized else 0
            size = self.chunk_size or n
            calls = (start > 0) + -(-(n - start) // size)
            # several recursive updates in one step: all of them, or none (each alone is atomic)
            with all_or_nothing(self, *self._beta_copies(weights)) if calls > 1 else contextlib.nullcontext():
                td_loss, q_sum = self._absorb(batch, weights, start, size)
        return TensorDict(
            td_loss=td_loss / n,
            q_values=q_sum / n,
            lsqi_lambda=torch.tensor(self.rls.lam, **f64),
            trace_P=self.rls.trace if self.initialized else torch.zeros((), **f64),
            initialized=torch.tensor(float(self.initialized), **f64),
            init_progress=torch.tensor(self.init_progress, **f64),
            num_updates=torch.tensor(float(self.num_updates), **f64),
        )

    def _absorb(self, batch: TensorDictBase, weights, start: int, size: int):
        """Phase 1 on the first ``start`` transitions, phase 2 on the rest in chunks of ``size``."""
        n = batch.shape[0]
        # (slicing a TensorDict costs more than the rank-1 update: skip it when it is a no-op)
        parts = [self._store_initial(batch if start == n else batch[:start], weights)] if start else []
        parts += [self._update(batch if (lo == 0 and size >= n) else batch[lo : lo + size], weights)
                  for lo in range(start, n, size)]
        return sum(sq for sq, _ in parts), sum(q for _, q in parts)  # (sum of delta^2, sum of Q(s, a))

    def _beta_copies(self, weights) -> list[torch.Tensor]:
        """beta as the loss holds it, and its target copy (phase 1 ends by writing beta0 to both)."""
        target = [self.loss.target_value_network_params.get(self._beta_key)] if self.loss.delay_value else []
        return [weights[0], *target]

    def _load_from_state_dict(self, state_dict, prefix, *args) -> None:
        # The stored chunk and the counter are checked before anything is copied (the covariance module
        # checks P); AtomicLoadStateDict restores everything if a later entry fails.
        check_state_tensor(state_dict, prefix + "init_features", self.init_features.shape)
        check_state_tensor(state_dict, prefix + "init_targets", self.init_targets.shape)
        count = check_state_tensor(state_dict, prefix + "init_count", (), floating=False)
        if count is not None:
            extra = state_dict.get(prefix + ("rls.columns.0." if self.covariance == "per_action" else "rls.") + "_extra_state")
            initialized = bool(extra["initialized"]) if isinstance(extra, dict) else self.initialized
            if (int(count) != self.init_samples) if initialized else not 0 <= int(count) < self.init_samples:
                raise ValueError(
                    f"{prefix}init_count: {int(count)} transitions stored, but the covariance is "
                    f"{'' if initialized else 'not '}initialised (init_samples = {self.init_samples})"
                )
        super()._load_from_state_dict(state_dict, prefix, *args)

    def _observation_features(self, batch: TensorDictBase, weights) -> torch.Tensor:
        """H = h(s) (eq. 10-11) with the hidden weights the loss holds."""
        _, weight, bias = weights
        return hidden_features(batch.get(self.observation_key), weight, bias, self.net.hidden.activation)

    def _store_initial(self, batch: TensorDictBase, weights) -> tuple[torch.Tensor, torch.Tensor]:
        """Phase 1: store H0 rows and T0 rows (T0[j, a_j] = r_j); initialise once N0 are stored."""
        k = batch.shape[0]
        beta = weights[0]
        H = self._observation_features(batch, weights)
        index = action_index(self.loss.action_space, batch.get(self.loss.tensor_keys.action), batch.shape)
        reward = batch.get(("next", self.loss.tensor_keys.reward)).reshape(k).to(torch.float64)
        q = (H @ beta).gather(-1, index.unsqueeze(-1)).squeeze(-1)
        T = torch.zeros(k, self.net.num_actions, dtype=torch.float64, device=H.device)
        T.scatter_(-1, index.unsqueeze(-1), reward.unsqueeze(-1))
        count = int(self.init_count)
        if count + k == self.init_samples:
            H0 = torch.cat([self.init_features[:count], H])
            T0 = torch.cat([self.init_targets[:count], T])
            alpha = self.alpha if self.init == "lsqi" else None
            # initialize() validates and raises before writing anything; the stored chunk and the
            # counter are committed only after it succeeded.
            beta0, _ = self.rls.initialize(H0, T0, alpha=alpha)
            beta.copy_(beta0)
            if self.loss.delay_value:
                # The start replaces the zero prior as a whole: the target network starts from it.
                self.loss.target_value_network_params.get(self._beta_key).data.copy_(beta)
        self.init_features[count : count + k] = H
        self.init_targets[count : count + k] = T
        self.init_count += k
        # Reported as the eq. 14 error of a zero prior would be: (r - Q(s, a))^2 with Q = H beta.
        return (reward - q).pow(2).sum(), q.sum()

    def _update(self, batch: TensorDictBase, weights) -> tuple[torch.Tensor, torch.Tensor]:
        """Phase 2: eq. 14 targets on the taken actions only, then the recursive update (eq. 15-16)."""
        k = batch.shape[0]
        beta = weights[0]
        H = self._observation_features(batch, weights)
        Q = H @ beta
        index = action_index(self.loss.action_space, batch.get(self.loss.tensor_keys.action), batch.shape).unsqueeze(-1)
        q = Q.gather(-1, index).squeeze(-1)
        target = self.loss.value_target(batch).to(torch.float64).reshape(k)
        delta = target - q
        y = q + self.eta * delta
        self.rls.update_taken(beta, H, index.squeeze(-1), y)
        return delta.pow(2).sum(), q.sum()


class GradientUpdater(nn.Module, OptimizationStepper):
    """One gradient step per batch, behind the same ``step(td) -> metrics`` as :class:`OSELMUpdater`.

    ``step`` sums the loss's ``loss*`` entries, back-propagates, optionally clips the gradient norm
    and steps the optimizer. It returns ``td_loss`` (the detached loss). Used for DQN and BPQL, so a
    script's update line reads the same for every algorithm. It is a
    :class:`torchrl.trainers.OptimizationStepper` too.

    Args:
        loss (LossModule): e.g. :class:`torchrl.objectives.DQNLoss`.
        optimizer (torch.optim.Optimizer): over the loss's parameters.

    Keyword Args:
        max_grad_norm (float, optional): clip the gradient norm to this value. Defaults to ``None``.
        lr (float, optional): the learning rate as given, for messages (make_bpql's optimizer has ``lr / 2``).

    A NaN or inf in a floating entry the loss reads (``loss.in_keys``) raises :class:`ValueError` naming
    the key, before anything changes. A NaN or inf loss (before the optimizer steps) or weight (after it:
    one ``isfinite`` over the parameters) raises :class:`DivergenceError` naming the step
    (:attr:`num_steps`, checkpointed) and the learning rate: the run is over.
    """

    def __init__(self, loss: nn.Module, optimizer: torch.optim.Optimizer, *, max_grad_norm: float | None = None,
                 lr: float | None = None) -> None:
        nn.Module.__init__(self)
        object.__setattr__(self, "loss", loss)
        self.optimizer = optimizer
        self.max_grad_norm = max_grad_norm
        self._params = [p for group in optimizer.param_groups for p in group["params"]]
        self.lr = float(optimizer.param_groups[0]["lr"] if lr is None else lr)
        self.num_steps = 0  # gradient steps taken

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "loss":
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def step(self, trainer_or_batch: Any, sub_batch: TensorDictBase | None = None) -> TensorDict:
        batch = trainer_or_batch if sub_batch is None else sub_batch
        if not isinstance(batch, TensorDictBase):
            raise TypeError(f"step expects a TensorDict of transitions, got {type(batch).__name__}.")
        refuse_non_finite(batch, getattr(self.loss, "in_keys", ()))  # before anything changes
        losses = self.loss(batch)
        total = sum(value for key, value in losses.items() if key.startswith("loss"))
        step = self.num_steps + 1
        if not bool(torch.isfinite(total)):
            raise DivergenceError(divergence_message("the loss (the Q-values)", step, self.lr), step=step)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self._params, self.max_grad_norm)
        self.optimizer.step()
        self.num_steps = step
        if not all_finite(self._params):
            raise DivergenceError(divergence_message("the weights", step, self.lr), step=step)
        return TensorDict(td_loss=total.detach())

    def state_dict(self, *args, **kwargs):
        return {"optimizer": self.optimizer.state_dict(), "num_steps": self.num_steps}

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.num_steps = int(state_dict.get("num_steps", 0))  # states written before it have none


def make_bpql(
    value_network: QValueActor | nn.Module,
    *,
    lr: float = _BPQL["lr"],
    action_space: str | TensorSpec | None = None,
) -> tuple[DQNLoss, GradientUpdater]:
    """The BPQL baseline of the paper: TorchRL's DQNLoss and plain SGD on every weight.

    Pass a value network built on ``OSELMQNet(..., trainable_hidden=True)``; step the returned updater
    once per collected transition (``frames_per_batch=1``), with no replay buffer and no target
    network (``delay_value=False``).

    ``lr`` is the paper's learning rate on 0.5 * (Q_new(s, a) - Q(s, a))^2. DQNLoss's ``"l2"`` loss is
    (Q_new - Q)^2, twice that, so the optimizer gets ``lr / 2``: the step is the same.

    Returns:
        ``(loss, updater)``: a :class:`torchrl.objectives.DQNLoss` and a :class:`GradientUpdater`.

    Examples:
        >>> from torchrl.data import OneHot
        >>> from torchrl.modules import QValueActor
        >>> from torchrl_rnql import OSELMQNet, make_bpql
        >>> net = OSELMQNet(4, 2, 32, seed=0, trainable_hidden=True)
        >>> loss, updater = make_bpql(QValueActor(net, spec=OneHot(2)), lr=0.1)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> updater.optimizer.param_groups[0]["lr"]
        0.05
    """
    loss = DQNLoss(value_network, delay_value=False, loss_function="l2", action_space=action_space)
    params = [p for p in loss.parameters() if p.requires_grad]
    if len(params) < 2:
        warnings.warn(
            "BPQL trains the hidden layer too: build the network with trainable_hidden=True.",
            stacklevel=2,
        )
    optimizer = torch.optim.SGD(params, lr=lr / 2)
    return loss, GradientUpdater(loss, optimizer, lr=lr)
