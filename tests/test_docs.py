"""Every ```python block in docs/ runs as written, and every result it shows is the result it gives.

A result is shown with a ``# -> expected`` comment on a ``print(...)`` line; ``...`` in it matches
anything (doctest's ELLIPSIS), so ``# -> 10 ...`` checks the first word. The docs' examples are part
of the contract: a changed result fails here, not in a reader's terminal.
"""
import contextlib
import doctest
import io
import pathlib
import re

import pytest

DOCS = pathlib.Path(__file__).resolve().parents[1] / "docs"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)
SHOWN = re.compile(r"^(?P<indent>\s*)(?P<call>print\(.*\))\s*#\s*->\s*(?P<expected>.*)$")


def _blocks():
    for page in sorted(DOCS.glob("*.md")):
        for i, code in enumerate(BLOCK.findall(page.read_text())):
            if "# doc-test: skip" not in code:
                yield pytest.param(code, id=f"{page.name}-{i}")


def _checked(code: str) -> tuple[str, int]:
    """``code`` with each ``print(...)  # -> expected`` line checking its output; and how many it checks."""
    lines, n = [], 0
    for line in code.splitlines():
        m = SHOWN.match(line)
        if m:
            n += 1
            line = f"{m['indent']}__expect__(lambda: {m['call']}, {m['expected']!r})"
        lines.append(line)
    return "\n".join(lines) + "\n", n


def _expect(call, expected: str) -> None:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        call()
    got = out.getvalue().strip()
    assert doctest.OutputChecker().check_output(expected.strip(), got, doctest.ELLIPSIS), \
        f"the docs show {expected!r}, the example printed {got!r}"


@pytest.mark.parametrize("code", list(_blocks()))
def test_doc_example_runs_and_shows_its_results(code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    source, _ = _checked(code)
    exec(compile(source, "<doc>", "exec"), {"__name__": "__doc_example__", "__expect__": _expect})


def test_a_wrong_shown_result_fails():
    source, n = _checked('print(1 + 1)  # -> 3\n')
    assert n == 1
    with pytest.raises(AssertionError, match="the docs show '3', the example printed '2'"):
        exec(compile(source, "<doc>", "exec"), {"__expect__": _expect})


def test_the_docs_show_results():
    shown = sum(_checked(p.values[0])[1] for p in _blocks())
    assert shown >= 8, shown
