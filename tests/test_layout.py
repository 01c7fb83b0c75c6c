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


SCRIPT_FOLDERS = ("benchmarks", "scripts", "tests")


def _edits_sys_path(node) -> bool:
    """``sys.path`` (read or written: any use of it) or pytest's ``monkeypatch.syspath_prepend``."""
    return isinstance(node, ast.Attribute) and (
        (node.attr == "path" and isinstance(node.value, ast.Name) and node.value.id == "sys")
        or node.attr == "syspath_prepend")


def _path_and_sibling_problems(source: str, local: set) -> list[str]:
    """Each use of sys.path and each import of a module named in ``local``, as ``line: what``."""
    problems = []
    for node in ast.walk(ast.parse(source)):
        if _edits_sys_path(node):
            problems.append(f"{node.lineno}: uses sys.path")
        if isinstance(node, ast.Import):
            names = {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = {node.module.split(".")[0]}
        else:
            continue
        if names & local:
            problems.append(f"{node.lineno}: imports a sibling script {sorted(names & local)}")
    return problems


@pytest.mark.parametrize("folder", SCRIPT_FOLDERS)
def test_no_script_imports_another_or_edits_sys_path(folder):
    """What benchmarks/, scripts/ and tests/ use comes from the installed packages: no file there edits
    sys.path or imports a module of these folders by name (shared test helpers are conftest fixtures)."""
    local = {p.stem for f in SCRIPT_FOLDERS for p in (REPO / f).glob("*.py")}
    problems = {p.name: found for p in sorted((REPO / folder).glob("*.py"))
                if (found := _path_and_sibling_problems(p.read_text(), local))}
    assert not problems, problems


def test_the_layout_check_finds_a_sys_path_edit_and_a_sibling_import():
    def found(code):
        return _path_and_sibling_problems(code, {"suite", "test_batched"})

    assert found("import sys\nsys.path.insert(0, 'benchmarks')") == ["2: uses sys.path"]
    assert found("def f(monkeypatch):\n    monkeypatch.syspath_prepend('x')") == ["2: uses sys.path"]
    assert found("import suite") == ["1: imports a sibling script ['suite']"]
    assert found("def f():\n    from test_batched import _run") == ["2: imports a sibling script ['test_batched']"]
    assert found("import os\nfrom torchrl_rnql.bench import suite\nos.path.join('a')") == []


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
