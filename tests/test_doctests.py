"""The ``Examples:`` of every docstring run as doctests (the examples are part of the contract).

Every module of ``torchrl_rnql`` and ``rnql_envs`` is found on disk with ``pkgutil`` (a new module is
picked up without editing this file) and gets a test of its own; none is skipped: a module that
fails to import fails its test. Modules without examples pass trivially.
"""
from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest
import torch

PACKAGES = ("torchrl_rnql", "rnql_envs")
OPTIONS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _module_names() -> list[str]:
    names = []
    for package in PACKAGES:
        pkg = importlib.import_module(package)
        names.append(package)
        # walk_packages imports each package to look inside it; onerror turns a broken subpackage
        # into a test failure (below) rather than a silently shorter list
        names += [info.name for info in pkgutil.walk_packages(pkg.__path__, prefix=package + ".",
                                                              onerror=names.append)]
    return sorted(set(names))


MODULES = _module_names()


def test_modules_were_found():
    assert {"torchrl_rnql.oselm.rls", "torchrl_rnql.loss", "rnql_envs.world"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # an example that writes a file writes it here
    torch.set_num_threads(1)
    module = importlib.import_module(name)
    tests = doctest.DocTestFinder(exclude_empty=True).find(module, name)
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    state = torch.random.get_rng_state()
    try:
        for test in sorted(tests, key=lambda t: t.name):
            runner.run(test)
    finally:
        torch.random.set_rng_state(state)
    results = runner.summarize(verbose=False)
    assert results.failed == 0, f"{results.failed} of {results.attempted} examples failed in {name}"
