"""Every ```python block in docs/ runs as a user runs it, and every result it shows is the result it gives.

Each block is saved as a ``.py`` file and run as a script, in a process of its own whose working
folder is a fresh temporary folder and whose environment is the test run's: ``__name__`` is
``"__main__"``, ``sys.argv[0]`` and ``sys.path[0]`` are the script's, and the globals are only its own.
So an example behaves as it does for a reader who saves it and runs ``python example.py``: one that
starts "spawn" workers without an ``if __name__ == "__main__":`` guard fails here (each worker re-runs
the unguarded script), as one that leans on a name defined by another block or by the test does.

Cost. Importing torch, tensordict and torchrl takes 3-8 s per interpreter (tensordict imports
torch._dynamo), and an interpreter that has them takes 3-4 s more to tear them down at exit, 30 times
over for the docs' examples. So an example that imports one of torch,
tensordict, torchrl or torchrl_rnql runs in a child forked from one interpreter that has imported
torch, tensordict and torchrl once (``_WarmPython``: ``runpy.run_path(script, run_name="__main__")``,
which is what ``python script.py`` does, then the interpreter's exit: the traceback and status 1 of an
uncaught exception, SystemExit's status, threads joined, atexit handlers run (multiprocessing's reaps
its workers), the streams flushed; then ``os._exit``, without the modules' teardown). It imports nothing of this project, so an example that forgets
``import rnql_envs`` still fails. The other examples, and every example with
``RNQL_DOCS_FRESH_PYTHON=1``, run as ``python <script>`` in a fresh interpreter.

A result is shown with a ``# -> expected`` comment on a ``print(...)`` line; ``...`` in it matches
anything (doctest's ELLIPSIS), so ``# -> 10 ...`` checks the first word. The docs' examples are part
of the contract: a changed result fails here, not in a reader's terminal. A block marked
``# doc-test: skip`` is left out (the reason is on that line, with the test that runs it instead).
"""
import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

DOCS = pathlib.Path(__file__).resolve().parents[1] / "docs"
BLOCK = re.compile(r"```python\n(.*?)```", re.S)
SHOWN = re.compile(r"^(?P<indent>\s*)(?P<call>print\(.*\))\s*#\s*->\s*(?P<expected>.*)$")
USES_TORCH = re.compile(r"^\s*(?:from|import)\s+(?:torch|torchrl|tensordict|torchrl_rnql)\b", re.M)
FRESH = os.environ.get("RNQL_DOCS_FRESH_PYTHON") == "1"
TIMEOUT_S = 300  # the slowest example (docs/sweeps.md, a 2-cell sweep in a spawned worker) takes ~10 s

# the checker the script imports, written next to it: it runs the print, captures what it printed and
# compares that with what the docs show, as doctest does
EXPECT_MODULE = '''\
import contextlib
import doctest
import io


def expect(call, expected):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        call()
    got = out.getvalue().strip()
    if not doctest.OutputChecker().check_output(expected.strip(), got, doctest.ELLIPSIS):
        raise AssertionError(f"the docs show {expected!r}, the example printed {got!r}")
'''
EXPECT_IMPORT = "from _doc_expect import expect as __expect__  # added by tests/test_docs.py\n"

# the warm interpreter: reads one JSON request a line ({"script", "stdout", "stderr"}), forks, and the
# child runs the script as `python script` would; the parent answers with the child's exit status
WARM_SERVER = '''\
import atexit, json, os, runpy, signal, sys, threading
import torch, tensordict, torchrl  # noqa: F401  (the slow imports, once; nothing of this project)
import torchrl.collectors, torchrl.data, torchrl.envs, torchrl.modules, torchrl.objectives  # noqa: F401, E401
print("ready", flush=True)
for line in sys.stdin:
    request = json.loads(line)
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        signal.alarm(request["timeout"])  # a hanging example is killed (SIGALRM), as subprocess.run's timeout does
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
            os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
        script = request["script"]
        os.chdir(os.path.dirname(script))
        sys.argv = [script]
        sys.path[0] = os.path.dirname(script)
        code = 0
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 0 if exit_.code is None else 1
            if not isinstance(exit_.code, (int, type(None))):
                print(exit_.code, file=sys.stderr)
        except BaseException:
            sys.excepthook(*sys.exc_info())
            code = 1
        # the interpreter's exit (threads joined, atexit handlers, streams flushed), less the teardown of
        # every module, which takes 3-4 s with torch loaded
        threading._shutdown()
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    print(json.dumps(os.waitstatus_to_exitcode(status)), flush=True)
os._exit(0)  # stdin closed: done (tearing torch down would take seconds)
'''


class _WarmPython:
    """One interpreter with torch imported; ``run(script)`` runs a script in a fork of it."""

    def __init__(self):
        self._proc = None

    def run(self, script: pathlib.Path) -> subprocess.CompletedProcess:
        if self._proc is None:
            self._proc = subprocess.Popen([sys.executable, "-c", WARM_SERVER], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, text=True, env=_env())
            assert self._proc.stdout.readline().strip() == "ready"
        out, err = script.with_suffix(".stdout"), script.with_suffix(".stderr")
        request = {"script": str(script), "stdout": str(out), "stderr": str(err), "timeout": TIMEOUT_S}
        self._proc.stdin.write(json.dumps(request) + "\n")
        self._proc.stdin.flush()
        answer = self._proc.stdout.readline()
        assert answer, f"the warm interpreter exited ({self._proc.wait()}) while running {script}"
        code = json.loads(answer)
        return subprocess.CompletedProcess([sys.executable, script.name], code, out.read_text(), err.read_text())

    def close(self):
        if self._proc is not None:
            self._proc.stdin.close()
            self._proc.wait(timeout=60)
            self._proc = None


@pytest.fixture(scope="module")
def warm_python():
    warm = _WarmPython()
    yield warm
    warm.close()


def _env() -> dict:
    return dict(os.environ, MPLBACKEND="Agg")


def _examples(page: pathlib.Path) -> list[tuple[str, str]]:
    """``(where, code)`` of each ```python block of ``page`` not marked ``# doc-test: skip``."""
    text = page.read_text()
    return [(f"{page.name} block {i}, line {text.count(chr(10), 0, m.start(1)) + 1}", m[1])
            for i, m in enumerate(BLOCK.finditer(text)) if "# doc-test: skip" not in m[1]]


def _blocks():
    for page in sorted(DOCS.glob("*.md")):
        for where, code in _examples(page):
            yield pytest.param(where, code, id=f"{page.name}-{where.split()[2].rstrip(',')}")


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


def _run_as_script(code: str, folder: pathlib.Path, warm: _WarmPython | None = None) -> subprocess.CompletedProcess:
    """Save ``code`` (its shown results checked) as ``folder/doc_example.py`` and run it as a script in
    ``folder``: in a fork of ``warm`` if given, else as ``python doc_example.py``."""
    source, n = _checked(code)
    if n:
        (folder / "_doc_expect.py").write_text(EXPECT_MODULE)
        source = EXPECT_IMPORT + source
    script = folder / "doc_example.py"
    script.write_text(source)
    if warm is not None:
        return warm.run(script)
    return subprocess.run([sys.executable, script.name], cwd=folder, env=_env(), capture_output=True, text=True,
                          timeout=TIMEOUT_S)


def _assert_ran(result: subprocess.CompletedProcess, where: str = "the example") -> None:
    assert result.returncode == 0, (
        f"{where}, run as a script, exited with {result.returncode}:\n{result.stderr[-4000:]}")


@pytest.mark.parametrize("where, code", list(_blocks()))
def test_doc_example_runs_as_a_script_and_shows_its_results(where, code, tmp_path, warm_python):
    warm = warm_python if USES_TORCH.search(code) and not FRESH else None
    _assert_ran(_run_as_script(code, tmp_path, warm), where)


@pytest.mark.parametrize("how", ["fresh", "warm"])
def test_a_wrong_shown_result_fails(how, tmp_path, warm_python):
    """A ``print(...)  # -> expected`` whose output differs fails the example, naming both."""
    warm = warm_python if how == "warm" else None
    source, n = _checked('print(1 + 1)  # -> 3\n')
    assert n == 1
    result = _run_as_script('print(1 + 1)  # -> 3\n', tmp_path, warm)
    assert result.returncode == 1
    assert "AssertionError: the docs show '3', the example printed '2'" in result.stderr
    _assert_ran(_run_as_script('print(1 + 1)  # -> 2\nprint("a b c")  # -> a ...\n', tmp_path, warm))


@pytest.mark.parametrize("how", ["fresh", "warm"])
def test_an_unguarded_spawn_example_fails(how, tmp_path, warm_python):
    """Workers started with "spawn" at a script's top level, without ``if __name__ == "__main__":``: each
    worker re-runs the script and the run ends in BrokenProcessPool (exec() in the test process passed
    it); guarded, it runs."""
    warm = warm_python if how == "warm" else None
    code = ('import concurrent.futures\nimport multiprocessing\n\n'
            'spawn = multiprocessing.get_context("spawn")\n'
            'with concurrent.futures.ProcessPoolExecutor(1, mp_context=spawn) as pool:\n'
            '    print(list(pool.map(abs, [-1])))  # -> [1]\n')
    result = _run_as_script(code, tmp_path, warm)
    assert result.returncode == 1
    assert "bootstrapping phase" in result.stderr and "BrokenProcessPool" in result.stderr
    guarded = 'if __name__ == "__main__":\n' + "".join(f"    {line}\n" for line in code.splitlines())
    _assert_ran(_run_as_script(guarded, tmp_path, warm))


def test_the_warm_interpreter_has_imported_nothing_of_the_project(tmp_path, warm_python):
    """An example that uses rnql_envs without importing it fails in the warm child as it does for a user;
    and the child sees its own folder, argv and __name__."""
    result = _run_as_script('import sys, os\nprint(sorted({m.split(".")[0] for m in sys.modules} & {"rnql_envs", "torchrl_rnql"}))'
                            '  # -> []\nprint(__name__, os.path.basename(sys.argv[0]), os.getcwd() == sys.path[0])'
                            '  # -> __main__ doc_example.py True\n', tmp_path, warm_python)
    _assert_ran(result)


def test_the_docs_show_results():
    shown = sum(_checked(p.values[1])[1] for p in _blocks())
    assert shown >= 8, shown
