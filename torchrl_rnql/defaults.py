"""The one table of defaults: every learner option of every algorithm, and the exploration's.

Every entry point reads this table and nothing else for its defaults: :func:`~torchrl_rnql.make_learner`,
:func:`~torchrl_rnql.batched.make_batched_learner`, :class:`~torchrl_rnql.OSELMUpdater`,
:class:`~torchrl_rnql.batched.BatchedRNQLUpdater`, :class:`~torchrl_rnql.oselm.batched.BatchedRLS`,
the exploration modules, :class:`~torchrl_rnql.experiments.config.TrainConfig` (``rnql-train``, the
protocol, the sweeps, the tuning). ``tests/test_defaults.py`` checks that each of them builds the same
learner from the same arguments. The robust preset's values are :data:`torchrl_rnql.robust.ROBUST`
(one dataclass; docs/robust.md).

Change a default here, once (docs/index.md, "Where to change one concept"). The module imports
nothing, so a command's ``--help`` answers without torch.

Examples:
    >>> from torchrl_rnql.defaults import learner_defaults
    >>> learner_defaults("rnql")["covariance"], learner_defaults("dqn")["lr"]
    ('per_action', 0.001)
"""
from __future__ import annotations

__all__ = ["ALGORITHMS", "BOLTZMANN", "LEARNERS", "learner_defaults"]

ALGORITHMS = ("rnql", "bpql", "dqn")
"""The algorithms the learner factories build."""

_SLFN = dict(num_hidden=50, activation="sigmoid", hidden_scale=1.0)  # the network of eq. 10-12 (RNQL and BPQL)

LEARNERS: dict = {
    # RNQL: the LSQI start (eq. 13) from N0 = init_samples random-action transitions, then recursive
    # least squares (eq. 15-16) with one covariance per action (docs/experiments.md says why).
    "rnql": dict(_SLFN, gamma=0.9, init="lsqi", init_samples=100, alpha=1.0, eta=1.0, forgetting=1.0,
                 max_trace=None, covariance="per_action", chunk_size=1),
    # BPQL: the same network, every weight by SGD on 0.5 (Q_new - Q)^2 (the paper's baseline).
    "bpql": dict(_SLFN, gamma=0.9, lr=0.1),
    # DQN (TorchRL's DQNLoss; an extra reference): an MLP, a replay, a target network, Adam.
    "dqn": dict(gamma=0.9, lr=1e-3, dqn_cells=(64, 64), replay_size=10_000, batch_size=32, target_update=500,
                max_grad_norm=10.0),
}
"""Each algorithm's learner options and their defaults."""

BOLTZMANN = dict(temperature=1.0, temperature_min=0.02, decay=0.999)
"""Boltzmann exploration (eq. 19-20): ``T_t = max(T_min, T_0 decay^t)``."""


def learner_defaults(algo: str) -> dict:
    """A copy of ``algo``'s row of :data:`LEARNERS`; a ValueError names an unknown algorithm."""
    if algo not in LEARNERS:
        raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    return dict(LEARNERS[algo])
