"""The state of an unfinished training run: what ``rnql-train --resume`` needs to continue exactly.

A run-state file holds the learner (the loss's parameters, the updater's P and counters, the
optimizer), the exploration schedule, the RNG states, the loop's counters and the actions taken so
far. The environment is not pickled: it is rebuilt from its seed and the recorded actions are
replayed into it, which restores the pose, the episode's step count and the environment's own RNG
(docs/reliability.md, "Resume").
"""
from __future__ import annotations

import hashlib
import json
import math
import pathlib
from typing import Any, Optional

import numpy as np
import torch

from torchrl_rnql.experiments.checkpoints import FORMAT_VERSION, CheckpointError, atomic_write_bytes, package_version

__all__ = ["RUN_STATE_KIND", "capture_rng", "check_run_state", "config_digest", "load_run_state", "restore_rng",
           "save_run_state", "world_digest"]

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


def config_digest(value) -> str:
    """SHA-256 of a JSON-able value in canonical form (sorted keys): the recorded options' fingerprint."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=repr).encode()).hexdigest()


def world_digest(world: str) -> str:
    """SHA-256 of the world file that ``world`` (a shipped name or a path) loads: an edit to it shows."""
    from rnql_envs import World

    return hashlib.sha256(pathlib.Path(World.load(world).source).read_bytes()).hexdigest()


def save_run_state(path, *, config: dict, algo: str, task: str, observation_size: int, num_actions: int,
                   loss: torch.nn.Module, updater: torch.nn.Module, exploration: torch.nn.Module,
                   counters: dict, actions: list[int], world: Optional[str] = None,
                   env_kwargs: Optional[dict] = None) -> pathlib.Path:
    """Write the run's state atomically (temporary file, fsync, rename), with the fingerprints of its
    options, its world file and its environment options (:func:`check_run_state` compares them)."""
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
        "actions": (actions.detach().to(torch.int8).clone() if isinstance(actions, torch.Tensor)
                    else torch.tensor(actions, dtype=torch.int8)),
        "config_sha256": config_digest(config),
        "world": world,
        "world_sha256": world_digest(world) if world is not None else None,
        "env_kwargs_sha256": config_digest(env_kwargs or {}),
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
    for key in ("config", "loss", "updater", "exploration", "rng", "counters", "actions", "config_sha256",
                "num_actions", "observation_size"):
        if key not in state:
            raise CheckpointError(f"{path}: the training state lacks {key!r}")
    _check_contents(path, state)
    return state


def _leaves(prefix: str, value):
    """Every tensor and float under ``value`` (nested dicts and lists), with its dotted name."""
    if isinstance(value, (torch.Tensor, float)):
        yield prefix, value
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(f"{prefix}.{key}", item)
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _leaves(f"{prefix}.{i}", item)


def _check_contents(path, state: dict) -> None:
    """The checks that need nothing but the file: fingerprint, finite values, action range, step counts."""
    config = state["config"]
    if not isinstance(config, dict) or state["config_sha256"] != config_digest(config):
        raise CheckpointError(f"{path}: config does not match its recorded SHA-256 (the options were edited)")
    for part in ("loss", "updater", "exploration", "counters"):
        for name, value in _leaves(part, state[part]):
            if isinstance(value, float) and not math.isfinite(value):
                raise CheckpointError(f"{path}: {name} is {value}, not a finite number")
            if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
                raise CheckpointError(f"{path}: {name} contains NaN or inf")
    counters = state["counters"]
    steps = counters.get("steps") if isinstance(counters, dict) else None
    if type(steps) is not int or steps < 0:
        raise CheckpointError(f"{path}: counters.steps must be an int >= 0, got {steps!r}")
    cap = config.get("max_train_steps")
    if type(cap) is int and steps > cap:
        raise CheckpointError(f"{path}: counters.steps {steps} exceeds max_train_steps {cap}")
    for key in ("collisions", "episodes", "checks"):
        value = counters.get(key, 0)
        if type(value) is not int or not 0 <= value <= steps:
            raise CheckpointError(f"{path}: counters.{key} must be an int in [0, steps], got {value!r}")
    actions = state["actions"]
    if not isinstance(actions, torch.Tensor) or actions.dim() not in (1, 2) or actions.is_floating_point():
        raise CheckpointError(f"{path}: actions must be a 1-D (one learner) or 2-D (steps, learners) integer tensor")
    if actions.shape[0] != steps:
        raise CheckpointError(f"{path}: {actions.shape[0]} actions are recorded for {steps} learning steps")
    n = state["num_actions"]
    if type(n) is not int or n < 1:
        raise CheckpointError(f"{path}: num_actions must be an int >= 1, got {n!r}")
    if actions.numel() and not (0 <= int(actions.min()) and int(actions.max()) < n):
        bad = int(actions.max()) if int(actions.max()) >= n else int(actions.min())
        raise CheckpointError(f"{path}: a recorded action is {bad}, outside the {n} actions [0, {n - 1}]")


def check_run_state(path, state: dict, *, world: str, env_kwargs: Optional[dict], task: str) -> None:
    """The checks against the run it resumes: the same task, the same world file (unchanged since the
    state was saved) and the same environment options; :class:`CheckpointError` naming the field."""
    if state.get("task") != task:
        raise CheckpointError(f"{path}: task is {state.get('task')!r}, not {task!r}")
    if state.get("world") != world:
        raise CheckpointError(f"{path}: world is {state.get('world')!r}, not {world!r}")
    if state.get("world_sha256") != world_digest(world):
        raise CheckpointError(f"{path}: world_sha256: the world file of {world!r} changed since the state was saved")
    if state.get("env_kwargs_sha256") != config_digest(env_kwargs or {}):
        raise CheckpointError(f"{path}: env_kwargs_sha256: the environment options differ from the recorded run's")
