"""Divergence: the one error a learner raises when its loss, weights or Q-values become NaN or inf.

Defined once here, imported by :mod:`torchrl_rnql.updaters` (which re-exports it), the batched
updaters and the exploration; it imports torch only.
"""
from __future__ import annotations

import torch

__all__ = ["DivergenceError", "all_finite", "divergence_message", "refuse_non_finite"]


class DivergenceError(ValueError):
    """A learner's loss or weights became NaN or inf on a finite batch: training cannot go on.

    Raised by the gradient updaters' ``step`` (:class:`GradientUpdater`, the batched BPQL and DQN
    updaters) with the step and the likely cause, e.g. a learning rate too large for the rewards and
    observations. ``rnql-train`` and ``rnql-swap-dqn`` print it as one line and exit with status 2.
    :class:`~torchrl_rnql.BoltzmannModule` and :class:`~torchrl_rnql.batched.BatchedBoltzmann` raise it
    (``step`` None) when the Q-values they sample from are NaN or inf; the training loop then names the step.
    """

    def __init__(self, message: str, *, step: int | None = None, what: str | None = None,
                 learners: list[int] | None = None) -> None:
        super().__init__(message)
        self.step = step
        self.what = what  # what became non-finite ("the Q-values of learners [2]"), where the raiser says
        self.learners = learners  # a batch's learners that diverged, where the raiser knows them


def divergence_message(what: str, step: int, lr: float) -> str:
    """The one wording of a :class:`DivergenceError`: what became non-finite, at which step, the likely cause."""
    return (f"{what} became NaN or inf at learning step {step}: the learning rate {lr:g} is too large for these "
            "rewards and observations (the updates overflowed); lower --lr")


def all_finite(tensors) -> bool:
    """Whether every entry of ``tensors`` is finite: one reduction per tensor, one host sync.

    A sum is NaN or inf when an entry is (or when finite entries near 1e308 overflow it: divergence too).
    """
    return bool(torch.isfinite(torch.stack([t.detach().sum() for t in tensors])).all())


def refuse_non_finite(batch, keys) -> None:
    """Raise ValueError naming the first of ``keys`` whose floating tensor in ``batch`` holds a NaN or inf
    (one :func:`all_finite` over them first: the usual, finite batch costs one host sync)."""
    read = [(key, batch.get(key, None)) for key in keys]
    read = [(key, v) for key, v in read if isinstance(v, torch.Tensor) and v.is_floating_point()]
    if read and not all_finite([v for _, v in read]):
        for key, value in read:
            if not bool(torch.isfinite(value).all()):
                raise ValueError(f"{key!r}: contains NaN or inf; the weights were not changed.")
