"""All-or-nothing state changes for modules (torch only): snapshots, and a ``load_state_dict`` that
leaves the module as it was when it fails.

``torch.nn.Module.load_state_dict`` copies entry by entry and reports a shape mismatch or a missing
key only at the end, so a failed load has already overwritten everything before the bad entry.
:class:`AtomicLoadStateDict` snapshots the module first and restores the snapshot if the load raises.
"""
from __future__ import annotations

import contextlib
import copy
from typing import Any, Iterator, List, Tuple

import torch
from torch import nn

__all__ = ["AtomicLoadStateDict", "all_or_nothing", "restore", "snapshot"]

_Entry = Tuple[nn.Module, dict, dict, dict, dict, Any]


def _has_extra_state(module: nn.Module) -> bool:
    return type(module).get_extra_state is not nn.Module.get_extra_state


def snapshot(module: nn.Module) -> List[_Entry]:
    """Everything :meth:`~torch.nn.Module.load_state_dict` can change, for :func:`restore`.

    For ``module`` and each submodule: which tensor object each parameter and buffer name holds
    (``assign=True`` replaces them), a clone of each one's values, and a deep copy of the extra state.
    """
    entries: List[_Entry] = []
    for mod in module.modules():
        params = {n: (p, p.detach().clone()) for n, p in mod._parameters.items() if p is not None}
        buffers = {n: (b, b.detach().clone()) for n, b in mod._buffers.items() if b is not None}
        extra = copy.deepcopy(mod.get_extra_state()) if _has_extra_state(mod) else None
        entries.append((mod, dict(mod._parameters), dict(mod._buffers), params, buffers, extra))
    return entries


def restore(entries: List[_Entry]) -> None:
    """Put back what :func:`snapshot` saw: the same tensor objects, with the same values."""
    with torch.no_grad():
        for mod, param_objs, buffer_objs, params, buffers, extra in entries:
            for name, obj in param_objs.items():
                mod._parameters[name] = obj
            for name, obj in buffer_objs.items():
                mod._buffers[name] = obj
            for obj, data in list(params.values()) + list(buffers.values()):
                obj.copy_(data)
            if extra is not None:
                mod.set_extra_state(extra)


@contextlib.contextmanager
def all_or_nothing(module: nn.Module, *tensors: torch.Tensor) -> Iterator[None]:
    """Run the ``with`` body as one change: if it raises, ``module`` (its whole state, as
    :func:`snapshot` sees it) and the values of ``tensors`` (state held elsewhere) are restored."""
    saved = snapshot(module), [(t, t.detach().clone()) for t in tensors]
    try:
        yield
    except BaseException:
        restore(saved[0])
        with torch.no_grad():
            for t, data in saved[1]:
                t.detach().copy_(data)
        raise


class AtomicLoadStateDict:
    """Mixin for an :class:`torch.nn.Module`: a ``load_state_dict`` that raises changes nothing.

    List it before ``nn.Module`` (or the class that derives from it) among the bases. Only the
    module on which ``load_state_dict`` is called snapshots (nested modules are loaded through
    ``_load_from_state_dict``), so the whole tree is covered by one snapshot.
    """

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        saved = snapshot(self)
        try:
            return super().load_state_dict(state_dict, strict=strict, assign=assign)
        except BaseException:
            restore(saved)
            raise


# --------------------------------------------------------------------------------------------
