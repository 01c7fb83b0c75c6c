"""The documentation site (docs/ pages + API reference from the docstrings) builds with warnings as errors.

Runs ``sphinx-build -W --keep-going -c docs/api docs <tmp>`` (the configuration is docs/api/conf.py)
in a subprocess, so that autodoc's imports stay out of the test process. 15-30 s on 2 cores.
"""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1", MPLBACKEND="Agg",
               SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
           "-c", str(ROOT / "docs" / "api"), "-d", str(out / ".doctrees"),
           str(ROOT / "docs"), str(out / "html")]
    proc = subprocess.run(cmd, cwd=out, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"sphinx-build failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return out / "html"


def _page(site, name: str) -> str:
    return (site / name).read_text(encoding="utf-8")


def test_narrative_pages_are_in_the_site(site):
    for name in ["index", "oselm", "torchrl", "worlds", "experiments", "results", "performance"]:
        assert (site / f"{name}.html").is_file(), name
    index = _page(site, "index.html")
    assert 'href="api/index.html"' in index  # the API reference is in the navigation


def test_api_pages_render_the_docstrings(site):
    rls = _page(site, "api/oselm.html")
    assert 'id="torchrl_rnql.oselm.rls.RecursiveLeastSquares"' in rls
    assert "The sequential phase of OS-ELM: recursive least squares on the output weights" in rls
    assert 'id="torchrl_rnql.oselm.lsqi.lsqi"' in rls
    assert 'id="torchrl_rnql.oselm.hidden.RandomHiddenLayer"' in rls
    assert 'id="torchrl_rnql.oselm.regressor.OSELM"' in rls

    loss = _page(site, "api/loss.html")
    assert 'id="torchrl_rnql.loss.RNQLLoss"' in loss
    assert "TD loss of random neural Q-learning" in loss
    assert "Keyword Arguments" in loss  # the Args / Keyword Args sections
    # the real constructor signature, not that of LossModule.__new__(*args, **kwargs)
    signature = loss.split('id="torchrl_rnql.loss.RNQLLoss"', 1)[1][:1500]
    assert "value_network" in signature and "delay_value" in signature
    assert "make_value_estimator" in loss and "&gt;&gt;&gt;" in loss  # the Examples section

    for page in ["modules", "exploration", "updaters", "switch", "evaluation", "experiments", "envs"]:
        assert 'class="sig-name descname"' in _page(site, f"api/{page}.html"), page


def test_submodules_are_discovered(site):
    envs = _page(site, "api/envs.html")
    for module in ["rnql_envs.world", "rnql_envs.tasks", "rnql_envs.robot"]:
        assert f'id="module-{module}"' in envs, module
    assert 'id="rnql_envs.world.World"' in envs
    assert 'id="module-torchrl_rnql.experiments"' in _page(site, "api/experiments.html")
