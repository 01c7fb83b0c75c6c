"""The math core: random hidden layers, LSQI, and recursive least squares (OS-ELM).

Torch only: nothing here imports TorchRL or knows about robots
(``python -c "import torchrl_rnql.oselm, sys; assert 'torchrl' not in sys.modules"``).

The equation numbers are those of Yang, Shi & Rong (2016), "Random neural Q-learning for
obstacle avoidance of a mobile robot in unknown environments":

* eq. 10-11: the single-hidden-layer network ``Q(s) = h(s) beta``
  -> :class:`RandomHiddenLayer` (:mod:`torchrl_rnql.oselm.hidden`);
* eq. 13 and 21-31: the initial output weights by least squares under the quadratic
  inequality constraint ``||beta||_F <= alpha`` (LSQI), solved by SVD and the secular equation
  -> :func:`lsqi`, :func:`secular_equation` (:mod:`torchrl_rnql.oselm.lsqi`);
* eq. 15-16: the sequential phase, recursive least squares one row at a time or a chunk
  at a time (Woodbury), with regularised forgetting -> :class:`RecursiveLeastSquares`
  (:mod:`torchrl_rnql.oselm.rls`), :class:`PerActionRLS` (:mod:`torchrl_rnql.oselm.per_action`);
* :class:`OSELM` composes the two into a plain online regressor (:mod:`torchrl_rnql.oselm.regressor`).

See docs/oselm.md.
"""
from torchrl_rnql.oselm.hidden import ACTIVATIONS, RandomHiddenLayer
from torchrl_rnql.oselm.lsqi import lsqi, secular_equation, solve_secular_equation
from torchrl_rnql.oselm.per_action import PerActionRLS
from torchrl_rnql.oselm.regressor import OSELM
from torchrl_rnql.oselm.rls import RecursiveLeastSquares

__all__ = [
    "ACTIVATIONS",
    "OSELM",
    "PerActionRLS",
    "RandomHiddenLayer",
    "RecursiveLeastSquares",
    "lsqi",
    "secular_equation",
    "solve_secular_equation",
]
