"""Build time only: the setuptools ``build_py`` that also installs ``rnql_envs.pth``.

pyproject.toml names it (``[tool.setuptools] cmdclass = {build_py = "rnql_envs._build.build_py"}``);
setuptools loads this file by path through ``package-dir``, without importing the package, so it
must not import anything from rnql_envs. The ``.pth`` file makes the gymnasium ids known in every
interpreter (see :mod:`rnql_envs.registration`), for wheels and for editable installs alike.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

__all__ = ["build_py"]  # noqa: F822 (made by the module __getattr__ below)


def _pth_file() -> tuple[str, str]:
    path = Path(__file__).with_name("registration.py")
    spec = importlib.util.spec_from_file_location("_rnql_envs_registration_at_build", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.PTH_FILE


def _make_build_py() -> type:
    from setuptools.command.build_py import build_py as _build_py

    class build_py(_build_py):
        """``build_py`` plus ``rnql_envs.pth`` at the top of the wheel (that is, of site-packages)."""

        def run(self) -> None:
            super().run()
            name, text = _pth_file()
            if self.editable_mode:
                # An editable wheel packs the folder that `install_lib` points at, not build_lib
                # (only a strict-mode editable install links build_lib, into no site dir).
                target = self.get_finalized_command("install").install_lib
            else:
                target = self.build_lib
            self.mkpath(target)
            self._pth_path = os.path.join(target, name)
            with open(self._pth_path, "w", encoding="utf-8") as fh:
                fh.write(text)

        def get_outputs(self, include_bytecode: bool = True) -> list[str]:
            outputs = list(super().get_outputs(include_bytecode))
            path = getattr(self, "_pth_path", None)
            if path is not None and not self.editable_mode:
                outputs.append(path)
            return outputs

    build_py.__qualname__ = "build_py"
    return build_py


def __getattr__(name: str):
    # setuptools resolves the cmdclass with getattr(module, "build_py"); building the class here
    # keeps `import rnql_envs._build` free of setuptools, which an installed project may lack.
    if name == "build_py":
        cls = _make_build_py()
        globals()["build_py"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
