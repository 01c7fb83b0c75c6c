"""The gymnasium ids of rnql_envs, and the start-up hook that makes them known in every interpreter.

``import rnql_envs`` registers the ids. So does importing gymnasium in an environment where the
project is installed: the installed file ``rnql_envs.pth`` runs :func:`install_import_hook` at
interpreter start-up, which registers the ids (with string entry points, so nothing of rnql_envs is
imported yet) the moment gymnasium is imported. That is what makes ``gym.make("RNQL/Avoidance-v0")``
work in a worker process started with the ``"spawn"`` method, which never runs the parent's
``import rnql_envs``; docs/worlds.md, "Vectorised and parallel environments", explains when each
form of the id works.

This module is loaded by the ``.pth`` file straight from its path, outside the package, so it must
stay importable on its own: standard library only, no relative imports, nothing heavy at import.
"""

import sys

__all__ = ["ENV_IDS", "VECTOR_ENTRY_POINTS", "PTH_FILE", "register_envs", "install_import_hook"]

ENV_IDS = {
    "RNQL/Avoidance-v0": ("rnql_envs.tasks:AvoidanceEnv", 1000),
    "RNQL/GoalSeeking-v0": ("rnql_envs.tasks:GoalSeekingEnv", 500),
    "RNQL/Navigation-v0": ("rnql_envs.tasks:NavigationEnv", 1000),
}
"""Registered ids -> (entry point, registered max_episode_steps)."""

VECTOR_ENTRY_POINTS = {
    "RNQL/Avoidance-v0": "rnql_envs.vector:AvoidanceVectorEnv",
    "RNQL/GoalSeeking-v0": "rnql_envs.vector:GoalSeekingVectorEnv",
    "RNQL/Navigation-v0": "rnql_envs.vector:NavigationVectorEnv",
}
"""Registered ids -> their ``vector_entry_point`` (``gymnasium.make_vec``, :mod:`rnql_envs.vector`)."""

PTH_FILE = (
    "rnql_envs.pth",
    # site.py executes a .pth line that starts with "import"; it must be one line, and its names
    # start with "_" so as not to shadow site.addpackage's locals on any Python. It finds the
    # package without importing it (asking the finders on sys.meta_path, so that an editable
    # install's finder answers too), runs this file by path and installs the hook. It avoids
    # importlib.util, which would cost every interpreter start-up a few milliseconds. Any
    # failure (the package was removed, an odd layout) leaves start-up untouched: the ids then
    # need `import rnql_envs` or the "rnql_envs:" prefix, as without the hook.
    "import sys; exec(\"try:\\n import os as _o, importlib.machinery as _m\\n"
    " for _f in sys.meta_path:\\n  _s = getattr(_f, 'find_spec', None) and _f.find_spec('rnql_envs', None)\\n"
    "  if _s: break\\n"
    " _p = _o.path.join(list(_s.submodule_search_locations)[0], 'registration.py')\\n"
    " _h = type(sys)('_rnql_envs_gym_hook')\\n _h.__file__ = _p\\n"
    " _m.SourceFileLoader(_h.__name__, _p).exec_module(_h)\\n"
    " sys.modules.setdefault(_h.__name__, _h)\\n _h.install_import_hook()\\n"
    "except Exception:\\n pass\")\n",
)
"""(name, contents) of the start-up file installed at the top of site-packages."""


def register_envs(gym=None) -> None:
    """Register :data:`ENV_IDS` with gymnasium (the module ``gym``, imported if None); idempotent."""
    if gym is None:
        import gymnasium as gym
    for env_id, (entry_point, max_steps) in ENV_IDS.items():
        # Registering twice (importlib.reload, or the hook and then `import rnql_envs`) must not
        # warn about overriding a registration.
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps,
                         vector_entry_point=VECTOR_ENTRY_POINTS[env_id])
        elif gym.registry[env_id].vector_entry_point is None:  # registered by an older copy of this module
            gym.registry[env_id].vector_entry_point = VECTOR_ENTRY_POINTS[env_id]


class _RegisterOnGymnasiumImport:
    """A ``sys.meta_path`` finder: lets the real finder load gymnasium, then registers the ids.

    It stays on ``sys.meta_path`` until gymnasium has been executed, not just found: libraries
    probe with ``importlib.util.find_spec("gymnasium")`` (torchrl does, at import) and throw the
    spec away, and a one-shot finder would be spent on the probe.
    """

    _rnql_envs_hook = True  # found by attribute: the .pth copy and the package copy are two classes

    def __init__(self) -> None:
        self._searching = False

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium" or self._searching:
            return None
        self._searching = True
        try:
            spec = None
            for finder in list(sys.meta_path):
                find_spec = None if finder is self else getattr(finder, "find_spec", None)
                spec = None if find_spec is None else find_spec(fullname, path, target)
                if spec is not None:
                    break
        finally:
            self._searching = False
        exec_module = getattr(getattr(spec, "loader", None), "exec_module", None)
        if exec_module is None:
            return spec
        hook = self

        def exec_module_then_register(module) -> None:
            exec_module(module)
            if hook in sys.meta_path:
                sys.meta_path.remove(hook)
            try:
                register_envs(module)
            except Exception:  # never break `import gymnasium`; `import rnql_envs` still registers
                pass

        # Patching the loader instance (not wrapping it) keeps gymnasium's resource reader etc.
        spec.loader.exec_module = exec_module_then_register
        return spec


def install_import_hook() -> None:
    """Register the ids when gymnasium is imported (now, if it already is). Run by ``rnql_envs.pth``."""
    gym = sys.modules.get("gymnasium")
    if gym is not None and hasattr(gym, "registry"):
        register_envs(gym)
        return
    if not any(getattr(finder, "_rnql_envs_hook", False) for finder in sys.meta_path):
        sys.meta_path.insert(0, _RegisterOnGymnasiumImport())
