"""The layering the package promises (docs/experiments.md, "The package layout")."""
import ast
import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]


def _modules_loaded_by(statement: str) -> set[str]:
    code = f"import sys; {statement}; print(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return set(out.split())


@pytest.mark.parametrize("statement, forbidden", [
    ("import torchrl_rnql.oselm", {"torchrl", "tensordict", "rnql_envs", "gymnasium"}),
    ("import torchrl_rnql", {"torch", "torchrl", "rnql_envs"}),
    ("import torchrl_rnql.experiments.config", {"torch", "torchrl"}),
    ("import torchrl_rnql.experiments.cli", {"torch", "torchrl", "gymnasium", "pymunk"}),
    ("import rnql_envs", {"torch", "torchrl", "torchrl_rnql"}),
    ("import torchrl_rnql.updaters, torchrl_rnql.switch, torchrl_rnql.learners", {"rnql_envs"}),
])
def test_layers_only_look_down(statement, forbidden):
    assert not (_modules_loaded_by(statement) & forbidden)


def test_lazy_top_level_names_resolve_to_their_modules():
    import torchrl_rnql

    for name in torchrl_rnql.__all__:
        value = getattr(torchrl_rnql, name)
        assert value.__module__.startswith("torchrl_rnql."), name
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        torchrl_rnql.nothing  # noqa: B018


def test_no_script_imports_another_or_edits_sys_path():
    for path in (REPO / "scripts").glob("*.py"):
        text = path.read_text()
        assert "sys.path" not in text, path
        tree = ast.parse(text)
        local = {p.stem for p in (REPO / "scripts").glob("*.py")}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            else:
                continue
            assert not set(names) & local, f"{path.name} imports a script: {names}"


def test_no_package_file_is_over_about_400_lines():
    sizes = {p.relative_to(REPO): len(p.read_text().splitlines())
             for root in ("torchrl_rnql", "envs") for p in (REPO / root).rglob("*.py")}
    too_long = {str(p): n for p, n in sizes.items() if n > 450}
    assert not too_long, too_long


def _robot_env_private_names() -> set[str]:
    """The private attributes of the robot envs (their instances and classes), less gymnasium.Env's own."""
    import gymnasium as gym
    import rnql_envs

    env = rnql_envs.NavigationEnv()
    names = {k for k in vars(env) if k.startswith("_")}
    for cls in type(env).__mro__:
        if cls.__module__.startswith("rnql_envs"):
            names |= {k for k in vars(cls) if k.startswith("_") and not k.startswith("__")}
    return names - set(dir(gym.Env))


def test_torchrl_rnql_uses_only_public_names_of_rnql_envs():
    # rnql_envs is the worlds' package: the TorchRL layer reads it through its public API only (its
    # vector env, rnql_envs.vector, serves what the C step needs), so that its internals can change
    private = _robot_env_private_names()
    assert {"_info", "_advance", "_fractions"} <= private
    found = []
    for path in (REPO / "torchrl_rnql").rglob("*.py"):
        tree = ast.parse(path.read_text())
        own = {node.attr for node in ast.walk(tree)  # names this module gives its own objects (self._x = ...)
               if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store)}
        for node in ast.walk(tree):
            where = f"{path.relative_to(REPO)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.Import):
                found += [f"{where} import {a.name}" for a in node.names if a.name.split(".")[0] == "rnql_envs"
                          and any(part.startswith("_") for part in a.name.split("."))]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "rnql_envs":
                parts = node.module.split(".") + [a.name for a in node.names]
                if any(part.startswith("_") for part in parts):
                    found.append(f"{where} from {node.module} import {', '.join(a.name for a in node.names)}")
            elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                if isinstance(node.value, ast.Name) and node.value.id == "rnql_envs":
                    found.append(f"{where} rnql_envs.{node.attr}")
                elif node.attr in private and node.attr not in own:
                    found.append(f"{where} .{node.attr} (a robot env's private attribute)")
    assert not found, found
