"""Sphinx configuration of the torchrl-rnql site (see "How this site is built" in docs/api/index.md).

The source directory is ``docs/`` (the narrative pages, in Markdown via MyST) and this folder is the
configuration directory, so the site builds with::

    sphinx-build -W --keep-going -c docs/api docs site

``tests/test_docs_site.py`` runs exactly that (into a temporary folder) in the default test suite.
"""
from __future__ import annotations

import importlib
import inspect
import pkgutil

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import make_refnode, nested_parse_with_titles

project = "torchrl-rnql"
author = "torchrl-rnql developers"
copyright = "torchrl-rnql developers"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "sweeps/modules"]

# The narrative pages of docs/, in order; docs/index.md stays a plain Markdown page that reads well
# on GitHub, and gets this (hidden) table of contents only when Sphinx reads it (see `_add_nav`).
NARRATIVE = ["oselm", "torchrl", "worlds", "experiments", "batched", "sweeps", "reliability", "results", "performance", "robust", "benchmarks",
             "unknown_worlds", "unknown_worlds_results"]

# -- MyST: the Markdown pages --------------------------------------------------------------------
myst_heading_anchors = 4  # GitHub-style slugs: the pages link to `worlds.md#the-tasks-and-...`

# -- autodoc / napoleon: the Google-style docstrings ---------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_class_signature = "mixed"
autodoc_preserve_defaults = True
add_module_names = False
napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_keyword = False  # "Keyword Args:" as a plain field list: it also takes "seed, options:" lines

# -- HTML ----------------------------------------------------------------------------------------
html_theme = "furo"
html_title = "torchrl-rnql"
html_static_path: list[str] = []


def _add_nav(app, docname, source):
    """Give docs/index.md the site's table of contents (narrative pages, then the API reference)."""
    if docname == root_doc:
        entries = "\n".join(NARRATIVE + ["api/index"])
        source[0] += f"\n\n```{{toctree}}\n:hidden:\n:maxdepth: 2\n\n{entries}\n```\n"


def _class_signature(app, what, name, obj, options, signature, return_annotation):
    """Show a class's constructor signature even where a base defines a generic ``__new__``.

    TorchRL's ``LossModule`` defines ``__new__(cls, *args, **kwargs)``, which autodoc prefers over
    ``__init__``; Python's own :func:`inspect.signature` picks ``__init__`` as a call would.
    """
    if what == "class" and signature == "(*args, **kwargs)":
        try:
            sig = inspect.signature(obj)
        except (TypeError, ValueError):
            return None
        return str(sig.replace(return_annotation=inspect.Signature.empty)), return_annotation
    return None


def _resolve_short_name(app, env, node, contnode):
    """Resolve ``:class:`OSELMUpdater``` written in another module by its unique documented name.

    The docstrings name this project's objects without their module (Python's domain looks in the
    current module only); a name that matches exactly one documented object of the role's kind
    links to it. Anything else (TorchRL's names, ambiguous ones) stays plain code, as before.
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    domain = env.get_domain("py")
    kinds = set(domain.objtypes_for_role(node["reftype"]) or ())
    matches = [
        (name, entry) for name, entry in domain.objects.items()
        if (name == target or name.endswith("." + target)) and entry.objtype in kinds and not entry.aliased
    ]
    if len(matches) != 1:
        return None
    name, entry = matches[0]
    return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode, name)


def walk_modules(package: str) -> list[str]:
    """``package`` and every public submodule below it, found on disk (``pkgutil``), sorted.

    A module whose name (or a parent's) starts with ``_`` is private and left out of the site; it
    still runs its doctests (tests/test_doctests.py walks all of them).
    """
    pkg = importlib.import_module(package)
    names = [package]
    if hasattr(pkg, "__path__"):
        for info in pkgutil.walk_packages(pkg.__path__, prefix=package + "."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return sorted(names)


class AutoModules(SphinxDirective):
    """``.. automodules:: package``: ``automodule`` for the package and each public submodule.

    Submodules are discovered when the site is built, so a new module appears without editing a page.
    Each object is documented once, in the module that defines it: a package's re-exports (its
    ``__all__``) are not repeated (``:ignore-module-all:``), so every name has a single target.

    Options: ``:no-submodules:`` documents the module alone.
    """

    required_arguments = 1
    option_spec = {"no-submodules": lambda arg: True}

    def run(self):
        package = self.arguments[0]
        modules = [package] if "no-submodules" in self.options else walk_modules(package)
        lines = []
        for i, name in enumerate(modules):
            if i:  # the submodules get a section each, under the page's title
                lines += [f"``{name}``", "-" * (len(name) + 4), ""]
            lines += [
                f".. automodule:: {name}",
                "   :members:",
                "   :ignore-module-all:",
                "   :show-inheritance:",
                "",
            ]
        node = nodes.section() if len(modules) > 1 else nodes.container()
        node.document = self.state.document
        nested_parse_with_titles(self.state, StringList(lines, source=f"<automodules {package}>"), node)
        return node.children


def setup(app):
    app.connect("source-read", _add_nav)
    app.connect("autodoc-process-signature", _class_signature)
    app.connect("missing-reference", _resolve_short_name)
    app.add_directive("automodules", AutoModules)
    return {"parallel_read_safe": True}
