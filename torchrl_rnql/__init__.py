"""torchrl-rnql: random neural Q-learning (OS-ELM value functions) for TorchRL.

Layers, from the bottom up:

* :mod:`torchrl_rnql.oselm` - the math core (random hidden layer, LSQI, recursive least squares);
* :mod:`torchrl_rnql.modules` and :mod:`torchrl_rnql.objectives` - the TorchRL layer.

The robot worlds live in the separate import package ``rnql_envs``.
"""
from torchrl_rnql.oselm import (
    OSELM,
    RandomHiddenLayer,
    RecursiveLeastSquares,
    lsqi,
    secular_equation,
    solve_secular_equation,
)
from torchrl_rnql.modules import BoltzmannModule, OSELMQNet
from torchrl_rnql.objectives import GradientUpdater, OSELMUpdater, RNQLLoss, make_bpql
from torchrl_rnql.behaviour import BehaviourSwitch, use_avoidance
from torchrl_rnql.evaluation import GreedyQPolicy, greedy_rollout, summarize_trials

__version__ = "0.1.0"

__all__ = [
    "OSELM",
    "RandomHiddenLayer",
    "RecursiveLeastSquares",
    "lsqi",
    "secular_equation",
    "solve_secular_equation",
    "OSELMQNet",
    "BoltzmannModule",
    "RNQLLoss",
    "OSELMUpdater",
    "GradientUpdater",
    "make_bpql",
    "BehaviourSwitch",
    "use_avoidance",
    "GreedyQPolicy",
    "greedy_rollout",
    "summarize_trials",
]
