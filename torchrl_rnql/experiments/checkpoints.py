"""Behaviour-module checkpoints: save atomically, load with checks, and the modules shipped in the wheel."""
from __future__ import annotations

import os
import pathlib
import tempfile
from importlib import resources

import torch

from torchrl_rnql.modules import OSELMQNet

__all__ = ["CheckpointError", "load_module", "save_module", "shipped_checkpoint", "atomic_write_bytes"]

_TASKS = ("avoidance", "goal_seeking")
_ALGOS = ("rnql", "bpql")


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or not a behaviour module; the message names the file."""


def shipped_checkpoint(task: str, algo: str = "rnql") -> pathlib.Path:
    """The path of a module shipped with the package (``<task>_<algo>.pt``; see docs/experiments.md)."""
    if task not in _TASKS:
        raise CheckpointError(f"no shipped module for task {task!r}; tasks are {list(_TASKS)}")
    if algo not in _ALGOS:
        raise CheckpointError(f"no shipped module for algo {algo!r}; algos are {list(_ALGOS)}")
    return pathlib.Path(str(resources.files("torchrl_rnql.experiments") / "shipped" / f"{task}_{algo}.pt"))


def atomic_write_bytes(path: pathlib.Path, write) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over ``path``.

    A crash mid-write leaves the old file (or none), never a truncated one.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def save_module(path, net: OSELMQNet, *, task: str, algo: str, config: dict, **extra) -> pathlib.Path:
    """Save a trained behaviour module: its weights and what rebuilds it (a few KB), atomically."""
    if task not in _TASKS:
        raise CheckpointError(f"task must be one of {list(_TASKS)}, got {task!r}")
    payload = {
        "task": task,
        "algo": algo,
        "net_kwargs": dict(in_features=net.in_features, num_actions=net.num_actions, num_hidden=net.num_hidden,
                           activation=net.hidden.activation, trainable_hidden=algo == "bpql"),
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "config": config,
        **extra,
    }
    path = pathlib.Path(path)
    atomic_write_bytes(path, lambda f: torch.save(payload, f))
    return path


def load_module(path, *, task: str | None = None) -> tuple[OSELMQNet, dict]:
    """Rebuild a module saved by :func:`save_module`; returns ``(net, checkpoint_dict)``.

    Raises :class:`CheckpointError` naming the file if it is missing, unreadable, not a behaviour
    module, holds non-finite weights, or (with ``task``) holds another task's module.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises EOFError, OSError, RuntimeError, UnpicklingError...
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path} is not a behaviour-module checkpoint")
    for key in ("task", "net_kwargs", "state_dict"):
        if key not in ckpt:
            raise CheckpointError(f"{path} is not a behaviour-module checkpoint (missing {key!r})")
    if ckpt["task"] not in _TASKS:
        raise CheckpointError(f"{path} holds an unknown task {ckpt['task']!r}; tasks are {list(_TASKS)}")
    if task is not None and ckpt["task"] != task:
        raise CheckpointError(f"{path} holds a {ckpt['task']!r} module, not a {task!r} module")
    for name, value in ckpt["state_dict"].items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(f"{path}: {name} contains NaN or inf")
    try:
        net = OSELMQNet(**ckpt["net_kwargs"])
        net.load_state_dict(ckpt["state_dict"])
    except (TypeError, RuntimeError, ValueError) as err:
        raise CheckpointError(f"{path} does not fit an OSELMQNet: {err}") from None
    return net, ckpt
