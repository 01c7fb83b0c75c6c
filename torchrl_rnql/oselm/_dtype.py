"""Buffers that follow a module's device moves but not its dtype casts (torch only)."""
from __future__ import annotations

from typing import Tuple

__all__ = ["KeepBufferDtypes"]


class KeepBufferDtypes:
    """Mixin for an :class:`torch.nn.Module`: the buffers named in ``_keep_dtype_buffers`` keep their dtype.

    ``module.to(device)``, ``.cuda()`` and the like move them as usual; ``.float()``, ``.double()``,
    ``.half()`` and ``.to(dtype)`` leave their dtype as it is (the covariance ``P`` of recursive
    least squares must stay float64, eq. 15-16). Everything else in the module follows the cast.

    It works through :meth:`torch.nn.Module._apply`, which every one of those methods calls (on each
    submodule too, so a parent's cast reaches the mixin). A buffer whose cast would change its dtype
    is converted from the original tensor, never from the cast one, so no precision is lost on the
    way: ``rls.float().double()`` leaves ``P`` bit-identical.

    List the mixin before ``nn.Module`` (or its subclass) among the bases.
    """

    _keep_dtype_buffers: Tuple[str, ...] = ()

    def _apply(self, fn, recurse=True):
        kept = {
            name: self._buffers[name]
            for name in self._keep_dtype_buffers
            if self._buffers.get(name) is not None
        }
        # nn.Module._apply takes ``recurse`` since torch 2.1; TorchRL's LossModule._apply does not,
        # so pass it only when it differs from the default.
        out = super()._apply(fn) if recurse else super()._apply(fn, recurse=False)
        for name, old in kept.items():
            new = self._buffers[name]
            if new is not old and new.dtype != old.dtype:
                self._buffers[name] = old.to(device=new.device)
        return out

