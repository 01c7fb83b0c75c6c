"""The state of an unfinished training run: what ``rnql-train --resume`` needs to continue exactly.

A run-state file holds the learner (the loss's parameters, the updater's P and counters, the
optimizer), the exploration schedule, the RNG states, the loop's counters and the actions taken so
far. The environment is not pickled: it is rebuilt from its seed and the recorded actions are
replayed into it, which restores the pose, the episode's step count and the environment's own RNG
(docs/reliability.md, "Resume").
"""
from __future__ import annotations

import pathlib
from typing import Any

import numpy as np
import torch

from torchrl_rnql.experiments.checkpoints import FORMAT_VERSION, CheckpointError, atomic_write_bytes, package_version

__all__ = ["RUN_STATE_KIND", "capture_rng", "load_run_state", "restore_rng", "save_run_state"]

RUN_STATE_KIND = "torchrl-rnql training state"


def capture_rng() -> dict:
    """torch's and numpy's global RNG states, as tensors (loadable with ``weights_only=True``)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
            "numpy_pos": int(pos), "numpy_has_gauss": int(has_gauss), "numpy_cached_gaussian": float(cached),
            "numpy_name": str(name)}


def restore_rng(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state((state["numpy_name"], state["numpy_keys"].numpy().astype(np.uint32), state["numpy_pos"],
                         state["numpy_has_gauss"], state["numpy_cached_gaussian"]))


def save_run_state(path, *, config: dict, algo: str, task: str, observation_size: int, num_actions: int,
                   loss: torch.nn.Module, updater: torch.nn.Module, exploration: torch.nn.Module,
                   counters: dict, actions: list[int]) -> pathlib.Path:
    """Write the run's state atomically (temporary file, fsync, rename)."""
    payload = {
        "kind": RUN_STATE_KIND,
        "format_version": FORMAT_VERSION,
        "package_version": package_version(),
        "algo": algo,
        "task": task,
        "observation_size": int(observation_size),
        "num_actions": int(num_actions),
        "config": config,
        "loss": {k: v.detach().cpu().clone() for k, v in loss.state_dict().items()},
        "updater": updater.state_dict(),
        "exploration": exploration.state_dict(),
        "rng": capture_rng(),
        "counters": dict(counters),
        "actions": torch.tensor(actions, dtype=torch.int8),
    }
    path = pathlib.Path(path)
    atomic_write_bytes(path, lambda f: torch.save(payload, f))
    return path


def load_run_state(path) -> dict[str, Any]:
    """Read a run-state file; :class:`CheckpointError` naming the file if it is not one."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"no training state at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # EOFError, OSError, RuntimeError, UnpicklingError...
        raise CheckpointError(f"not a torchrl-rnql checkpoint ({path}): {type(err).__name__}: {err}") from None
    if not isinstance(state, dict) or state.get("kind") != RUN_STATE_KIND:
        kind = state.get("kind") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"not a torchrl-rnql training state ({path}): kind is {kind!r}")
    if state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {state.get('format_version')!r} is not "
                              f"{FORMAT_VERSION}, the one this torchrl-rnql reads")
    for key in ("config", "loss", "updater", "exploration", "rng", "counters", "actions"):
        if key not in state:
            raise CheckpointError(f"{path}: the training state lacks {key!r}")
    return state
