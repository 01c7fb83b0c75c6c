"""Behaviour-module checkpoints: save atomically, load with checks, and the modules shipped in the wheel."""
from __future__ import annotations

import contextlib
import hashlib
import pathlib
from importlib import resources

import torch
from rnql_envs import atomic_write

from torchrl_rnql.modules import OSELMQNet

__all__ = ["FORMAT_VERSION", "MODULE_KIND", "CheckpointError", "OutputError", "atomic_write_bytes",
           "check_fresh_output", "check_writable", "load_module", "package_version", "save_module",
           "shipped_checkpoint"]

_TASKS = ("avoidance", "goal_seeking")
_ALGOS = ("rnql", "bpql", "dqn")
_SHIPPED_ALGOS = ("rnql", "bpql")
_NUM_ACTIONS = 5
_OBSERVATION_SIZES = {"avoidance": None, "goal_seeking": 2}  # avoidance: one entry per range sensor

MODULE_KIND = "torchrl-rnql behaviour module"
FORMAT_VERSION = 1
"""The checkpoint format this package writes and reads (files without one are read as format 0)."""


def package_version() -> str:
    from torchrl_rnql import __version__

    return __version__


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or not a behaviour module; the message names the file."""


class OutputError(Exception):
    """An output folder that cannot take a run's files (a file, read-only, full) or holds another run's
    files; the message names the path and what was kept."""


def check_writable(folder) -> pathlib.Path:
    """Create ``folder`` if needed and probe it with a small atomic write; :class:`OutputError` if it
    is a file, cannot be created, or cannot be written (read-only, full). Nothing is left behind."""
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"--out {folder} is a file, not a folder")
    probe = folder / ".rnql-write-probe"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(probe, b"torchrl-rnql checks that this folder takes files\n" * 64)
        probe.unlink()
    except OSError as err:
        with contextlib.suppress(OSError):
            probe.unlink()
        raise OutputError(f"--out {folder} cannot be written: {err.strerror or err}") from None
    return folder


def check_fresh_output(out, paths, *, overwrite: bool = False, resume_hint=None) -> None:
    """Refuse a fresh run whose files (``paths``) already exist in ``out``, unless ``overwrite``; then
    probe ``out`` for writing (:func:`check_writable`). ``resume_hint``, an existing state file, is
    named in the message as the way to continue."""
    taken = [pathlib.Path(p) for p in paths if pathlib.Path(p).exists()]
    if taken and not overwrite:
        hint = (f"continue it with --resume {resume_hint}, or pass --overwrite to start again"
                if resume_hint is not None else "pass --overwrite to replace it, or choose another --out")
        raise OutputError(f"{taken[0]} already exists (another run's {'state' if resume_hint else 'file'}); {hint}")
    check_writable(out)


def shipped_checkpoint(task: str, algo: str = "rnql") -> pathlib.Path:
    """The path of a module shipped with the package (``<task>_<algo>.pt``; see docs/experiments.md)."""
    if task not in _TASKS:
        raise CheckpointError(f"no shipped module for task {task!r}; tasks are {list(_TASKS)}")
    if algo not in _SHIPPED_ALGOS:
        raise CheckpointError(f"no shipped module for algo {algo!r}; algos are {list(_SHIPPED_ALGOS)}")
    return pathlib.Path(str(resources.files("torchrl_rnql.experiments") / "shipped" / f"{task}_{algo}.pt"))


def atomic_write_bytes(path: pathlib.Path, write) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over ``path``.

    A crash mid-write leaves the old file (or none), never a truncated one; the file gets the
    umask's mode, and no temporary stays behind. This is :func:`rnql_envs.atomic_write`, the
    project's one atomic writer (docs/reliability.md, "Files").
    """
    atomic_write(pathlib.Path(path), write)


def state_digest(state_dict: dict) -> str:
    """SHA-256 of the tensors' names, dtypes, shapes and bytes: detects a silently corrupted file."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        value = state_dict[name]
        h.update(name.encode())
        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().contiguous()
            h.update(f"{value.dtype}{tuple(value.shape)}".encode())
            h.update(value.numpy().tobytes() if value.dtype != torch.bfloat16 else value.float().numpy().tobytes())
    return h.hexdigest()


def _net_kwargs(net, algo: str) -> dict:
    """What rebuilds ``net``: ``OSELMQNet``'s arguments, or for ``"dqn"`` a ``torchrl.modules.MLP``'s
    (``in_features``, ``num_actions`` = its ``out_features``, ``num_cells``; tanh layers)."""
    if algo == "dqn":
        cells = getattr(net, "num_cells", None)
        if not hasattr(net, "out_features") or not isinstance(cells, (list, tuple)):
            raise CheckpointError(f"a dqn module is a torchrl.modules.MLP, got {type(net).__name__}")
        return dict(in_features=int(net.in_features), num_actions=int(net.out_features), num_cells=[int(c) for c in cells])
    return dict(in_features=net.in_features, num_actions=net.num_actions, num_hidden=net.num_hidden,
                activation=net.hidden.activation, trainable_hidden=algo == "bpql")


def _build_mlp(kwargs: dict):
    """A ``torchrl.modules.MLP`` from a dqn checkpoint's ``net_kwargs``; CheckpointError names what is malformed."""
    from torchrl.modules import MLP

    cells = kwargs.get("num_cells")
    if not isinstance(cells, list) or not cells or not all(type(c) is int and c >= 1 for c in cells):
        raise CheckpointError(f"num_cells must be a non-empty list of positive ints, got {cells!r}")
    if set(kwargs) != {"in_features", "num_actions", "num_cells"}:
        raise CheckpointError(f"a dqn module's net_kwargs are in_features, num_actions, num_cells; got {sorted(kwargs)}")
    if not all(type(kwargs[k]) is int and kwargs[k] >= 1 for k in ("in_features", "num_actions")):
        raise CheckpointError(f"in_features and num_actions must be positive ints, got {kwargs['in_features']!r}, "
                              f"{kwargs['num_actions']!r}")
    return MLP(in_features=kwargs["in_features"], out_features=kwargs["num_actions"], num_cells=cells)


def save_module(path, net: OSELMQNet, *, task: str, algo: str, config: dict, **extra) -> pathlib.Path:
    """Save a trained behaviour module: its weights, what rebuilds it and its metadata, atomically.

    ``net`` is an ``OSELMQNet`` (``"rnql"``, ``"bpql"``) or a ``torchrl.modules.MLP`` (``"dqn"``).
    """
    if task not in _TASKS:
        raise CheckpointError(f"task must be one of {list(_TASKS)}, got {task!r}")
    if algo not in _ALGOS:
        raise CheckpointError(f"algo must be one of {list(_ALGOS)}, got {algo!r}")
    kwargs = _net_kwargs(net, algo)
    payload = {
        "kind": MODULE_KIND,
        "format_version": FORMAT_VERSION,
        "package_version": package_version(),
        "task": task,
        "algo": algo,
        "observation_size": kwargs["in_features"],
        "num_actions": kwargs["num_actions"],
        "net_kwargs": kwargs,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "config": config,
        **extra,
    }
    payload["sha256"] = state_digest(payload["state_dict"])
    path = pathlib.Path(path)
    atomic_write_bytes(path, lambda f: torch.save(payload, f))
    return path


def _refuse(path, why: str):
    raise CheckpointError(f"not a torchrl-rnql checkpoint ({path}): {why}")


def load_module(path, *, task: str | None = None) -> tuple[OSELMQNet, dict]:
    """Rebuild a module saved by :func:`save_module`; returns ``(net, checkpoint_dict)`` (the net is an
    ``OSELMQNet``, or a ``torchrl.modules.MLP`` for a ``"dqn"`` module).

    Raises :class:`CheckpointError` naming the file if it is missing, unreadable (empty, truncated,
    corrupted), not a behaviour module, of another format version, inconsistent with its metadata,
    holds non-finite weights, or (with ``task``) holds another task's module.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises EOFError, OSError, RuntimeError, UnpicklingError...
        _refuse(path, f"{type(err).__name__}: {err}" if str(err) else type(err).__name__)
    if not isinstance(ckpt, dict):
        _refuse(path, f"it holds a {type(ckpt).__name__}, not a checkpoint dict")
    version = ckpt.get("format_version", 0)
    if version not in (0, FORMAT_VERSION):
        _refuse(path, f"format version {version!r}; this torchrl-rnql reads 0 and {FORMAT_VERSION}")
    if version >= 1 and ckpt.get("kind") != MODULE_KIND:
        _refuse(path, f"kind is {ckpt.get('kind')!r}, not {MODULE_KIND!r}")
    for key in ("task", "net_kwargs", "state_dict"):
        if key not in ckpt:
            _refuse(path, f"missing {key!r}")
    if ckpt["task"] not in _TASKS:
        raise CheckpointError(f"{path} holds an unknown task {ckpt['task']!r}; tasks are {list(_TASKS)}")
    if task is not None and ckpt["task"] != task:
        raise CheckpointError(f"{path} holds a {ckpt['task']!r} module, not a {task!r} module")
    kwargs = ckpt["net_kwargs"]
    if not isinstance(kwargs, dict) or not isinstance(ckpt["state_dict"], dict):
        _refuse(path, "net_kwargs and state_dict must be mappings")
    algo = ckpt.get("algo", ckpt.get("config", {}).get("algo") if isinstance(ckpt.get("config"), dict) else None)
    if version >= 1:
        if algo not in _ALGOS:
            raise CheckpointError(f"{path}: unknown algo {algo!r}; algos are {list(_ALGOS)}")
        if algo != "dqn" and kwargs.get("trainable_hidden") != (algo == "bpql"):
            raise CheckpointError(f"{path}: a {algo} module must have trainable_hidden={algo == 'bpql'}")
        for key, expected in (("observation_size", kwargs.get("in_features")), ("num_actions", kwargs.get("num_actions"))):
            if ckpt.get(key) != expected:
                raise CheckpointError(f"{path}: {key} {ckpt.get(key)!r} does not match the network's {expected!r}")
    if kwargs.get("num_actions") != _NUM_ACTIONS:
        raise CheckpointError(f"{path}: a behaviour module has {_NUM_ACTIONS} actions, got {kwargs.get('num_actions')!r}")
    expected_obs = _OBSERVATION_SIZES[ckpt["task"]]
    if expected_obs is not None and kwargs.get("in_features") != expected_obs:
        raise CheckpointError(f"{path}: a {ckpt['task']} module reads {expected_obs} inputs, got {kwargs.get('in_features')!r}")
    if version >= 1 and ckpt.get("sha256") != state_digest(ckpt["state_dict"]):
        _refuse(path, "its weights do not match their recorded SHA-256 (the file is corrupted)")
    for name, value in ckpt["state_dict"].items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(f"{path}: {name} contains NaN or inf")
    if algo == "dqn":
        try:
            net = _build_mlp(kwargs)
        except CheckpointError as err:
            raise CheckpointError(f"{path}: {err}") from None
    try:
        if algo != "dqn":
            net = OSELMQNet(**kwargs)
        net.load_state_dict(ckpt["state_dict"])
    except (TypeError, RuntimeError, ValueError) as err:
        raise CheckpointError(f"{path} does not fit an {type(net).__name__ if algo == 'dqn' else 'OSELMQNet'}: "
                              f"{err}") from None
    return net, ckpt
