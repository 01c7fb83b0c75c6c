"""The paper's experiments as library code (docs/experiments.md).

* :mod:`~torchrl_rnql.experiments.config` - :class:`TrainConfig` and its validation (no torch);
* :mod:`~torchrl_rnql.experiments.behaviours` - the avoidance and goal-seeking tasks and their stop rules;
* :mod:`~torchrl_rnql.experiments.training` - the online training loop (``rnql-train``);
* :mod:`~torchrl_rnql.experiments.checkpoints` - saving and loading behaviour modules, the shipped ones;
* :mod:`~torchrl_rnql.experiments.navigation` - combined navigation by the switch of eq. 9 (``rnql-navigate``);
* :mod:`~torchrl_rnql.experiments.protocol`, :mod:`~torchrl_rnql.experiments.reproduction` and
  :mod:`~torchrl_rnql.experiments.report` - the reproduction of the paper's tables (``rnql-reproduce``);
* :mod:`~torchrl_rnql.experiments.swap` - RNQL swapped into a TorchRL DQN pipeline (``rnql-swap-dqn``);
* :mod:`~torchrl_rnql.experiments.cli` - the command-line entry points.

This package uses the robot worlds of ``rnql_envs``; the rest of ``torchrl_rnql`` does not.
Submodules are imported on demand, so importing this package is cheap.
"""
