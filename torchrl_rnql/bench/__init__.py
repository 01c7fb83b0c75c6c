"""The learning benchmark suite behind ``rnql-bench`` (docs/benchmarks.md): every task x algorithm x seed.

* :mod:`~torchrl_rnql.bench.tasks` - the tasks, algorithms, thresholds, budgets and untuned options;
* :mod:`~torchrl_rnql.bench.records` - the run records (JSON Lines, one atomic append per record);
* :mod:`~torchrl_rnql.bench.gym_runs` - rnql, rnql-robust, bpql and dqn on the gymnasium control tasks;
* :mod:`~torchrl_rnql.bench.robot_runs` - the robot tasks (the protocol's batches, then navigation);
* :mod:`~torchrl_rnql.bench.sb3` - Stable-Baselines3 DQN, the peer (the ``bench`` extra);
* :mod:`~torchrl_rnql.bench.suite` - which runs a call makes, and the options they take;
* :mod:`~torchrl_rnql.bench.tuning` - equal tuning budgets on the gym tasks, and the robust tuning tables;
* :mod:`~torchrl_rnql.bench.report` - the page, computed from the records only;
* :mod:`~torchrl_rnql.bench.cli` - the ``rnql-bench`` command;
* :mod:`~torchrl_rnql.bench.reactive`, :mod:`~torchrl_rnql.bench.reactive_tuning` - two navigators that
  learn nothing (a potential field, a bug-style follower), the baselines of the learned one, and their tuning.

The bench composes the package (:mod:`torchrl_rnql`, :mod:`torchrl_rnql.experiments`) and the worlds
(:mod:`rnql_envs`); nothing below it imports it. Importing this package imports nothing else.
"""
