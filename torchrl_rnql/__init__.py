"""torchrl-rnql: random neural Q-learning (OS-ELM value functions) for TorchRL.

Layers, from the bottom up (each imports only the ones below it):

* :mod:`torchrl_rnql.oselm` - the math core (random hidden layer, LSQI, recursive least squares);
  torch only;
* :mod:`torchrl_rnql.modules`, :mod:`torchrl_rnql.exploration`, :mod:`torchrl_rnql.loss`,
  :mod:`torchrl_rnql.updaters`, :mod:`torchrl_rnql.switch`, :mod:`torchrl_rnql.evaluation` - the
  TorchRL layer;
* :mod:`torchrl_rnql.experiments` - the paper's protocol as library code (training, checkpoints,
  navigation, reproduction, the command-line entry points); it uses the robot worlds of ``rnql_envs``.

The names below are imported lazily (PEP 562), so ``import torchrl_rnql.oselm`` loads no TorchRL and
a command's ``--help`` loads no torch.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS = {
    "OSELM": "torchrl_rnql.oselm",
    "PerActionRLS": "torchrl_rnql.oselm",
    "RandomHiddenLayer": "torchrl_rnql.oselm",
    "RecursiveLeastSquares": "torchrl_rnql.oselm",
    "lsqi": "torchrl_rnql.oselm",
    "secular_equation": "torchrl_rnql.oselm",
    "solve_secular_equation": "torchrl_rnql.oselm",
    "OSELMQNet": "torchrl_rnql.modules",
    "BoltzmannModule": "torchrl_rnql.exploration",
    "RNQLLoss": "torchrl_rnql.loss",
    "OSELMUpdater": "torchrl_rnql.updaters",
    "GradientUpdater": "torchrl_rnql.updaters",
    "DivergenceError": "torchrl_rnql.updaters",
    "make_bpql": "torchrl_rnql.updaters",
    "BehaviourSwitch": "torchrl_rnql.switch",
    "use_avoidance": "torchrl_rnql.switch",
    "GreedyQPolicy": "torchrl_rnql.evaluation",
    "greedy_rollout": "torchrl_rnql.evaluation",
    "summarize_trials": "torchrl_rnql.evaluation",
    "Learner": "torchrl_rnql.learners",
    "make_learner": "torchrl_rnql.learners",
    "FittedQUpdater": "torchrl_rnql.robust",
    "ScaledOSELMQNet": "torchrl_rnql.robust",
    "ROBUST": "torchrl_rnql.robust",
    "RobustPreset": "torchrl_rnql.robust",
    "robust_exploration": "torchrl_rnql.robust",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'torchrl_rnql' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access skips __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs
    from torchrl_rnql.evaluation import GreedyQPolicy, greedy_rollout, summarize_trials
    from torchrl_rnql.exploration import BoltzmannModule
    from torchrl_rnql.learners import Learner, make_learner
    from torchrl_rnql.loss import RNQLLoss
    from torchrl_rnql.modules import OSELMQNet
    from torchrl_rnql.robust import (
        ROBUST,
        FittedQUpdater,
        RobustPreset,
        ScaledOSELMQNet,
        robust_exploration,
    )
    from torchrl_rnql.oselm import (
        OSELM,
        PerActionRLS,
        RandomHiddenLayer,
        RecursiveLeastSquares,
        lsqi,
        secular_equation,
        solve_secular_equation,
    )
    from torchrl_rnql.switch import BehaviourSwitch, use_avoidance
    from torchrl_rnql.updaters import DivergenceError, GradientUpdater, OSELMUpdater, make_bpql
