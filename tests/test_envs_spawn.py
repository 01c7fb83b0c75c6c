"""The gymnasium ids in worker processes started with "spawn", and the start-up hook behind them.

A spawned worker is a fresh interpreter: it never runs the parent's ``import rnql_envs``, so a bare
id works there only if the installed ``rnql_envs.pth`` registered it (see rnql_envs.registration).
The ``"rnql_envs:"`` prefix works everywhere. The worker factories are ``functools.partial`` s of
gymnasium/torchrl callables, pickled by reference: a function of this module would make the worker
import this module, and with it rnql_envs, and hide the problem under test.
"""

import functools
import os
import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import rnql_envs  # noqa: F401  (the parent process knows the ids; the workers must not need it)
from rnql_envs.registration import ENV_IDS, PTH_FILE

pytestmark = pytest.mark.integration

ROOT = pathlib.Path(__file__).resolve().parents[1]
PREFIXED = "rnql_envs:RNQL/Avoidance-v0"
BARE = "RNQL/Avoidance-v0"
HOOK_ACTIVE = "_rnql_envs_gym_hook" in sys.modules
needs_hook = pytest.mark.skipif(
    not HOOK_ACTIVE,
    reason="rnql_envs.pth is not installed in this environment (pyproject needs "
    "cmdclass = {build_py = \"rnql_envs._build.build_py\"}, then reinstall)",
)


def _run(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT / "tests", env=env, timeout=120)


def _gymnasium_async(env_id: str) -> None:
    envs = gym.vector.AsyncVectorEnv([functools.partial(gym.make, env_id)] * 2, context="spawn")
    try:
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (2, 5)
        for _ in range(2):
            obs, reward, terminated, truncated, _ = envs.step(np.array([2, 2]))
        assert obs.shape == (2, 5) and reward.shape == (2,)
    finally:
        envs.close()


def _torchrl_parallel(env_id: str) -> None:
    torch = pytest.importorskip("torch")
    from torchrl.envs import ParallelEnv
    from torchrl.envs.libs.gym import GymEnv

    torch.set_num_threads(1)
    env = ParallelEnv(2, functools.partial(GymEnv, env_id), mp_start_method="spawn")
    try:
        td = env.rollout(2, break_when_any_done=False)
        assert td.batch_size == (2, 2)
        assert td["next", "observation"].shape == (2, 2, 5)
    finally:
        env.close()


def test_prefixed_id_in_gymnasium_async_vector_env_with_spawn():
    _gymnasium_async(PREFIXED)


def test_prefixed_id_in_torchrl_parallel_env_with_spawn():
    _torchrl_parallel(PREFIXED)


@needs_hook
def test_bare_id_in_gymnasium_async_vector_env_with_spawn():
    _gymnasium_async(BARE)


@needs_hook
def test_bare_id_in_torchrl_parallel_env_with_spawn():
    _torchrl_parallel(BARE)


def test_spec_resolved_in_the_parent_needs_no_hook():
    # gym.make_vec and gym.make(spec) ship the EnvSpec (a string entry point) to the workers.
    envs = gym.make_vec(BARE, num_envs=2, vectorization_mode="async", vector_kwargs={"context": "spawn"})
    try:
        assert envs.reset(seed=0)[0].shape == (2, 5)
    finally:
        envs.close()


_WITHOUT_HOOK = (
    "import sys\n"
    "sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, '_rnql_envs_hook', False)]\n"
    "sys.modules.pop('_rnql_envs_gym_hook', None)\n"
)


def test_bare_id_needs_the_hook_or_the_prefix():
    code = _WITHOUT_HOOK + (
        "import gymnasium as gym\n"
        "try:\n"
        "    gym.make('RNQL/Avoidance-v0')\n"
        "except gym.error.NamespaceNotFound:\n"
        "    pass\n"
        "else:\n"
        "    raise AssertionError('the bare id resolved without the hook')\n"
        "gym.make('rnql_envs:RNQL/Avoidance-v0').reset(seed=0)\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr


def test_startup_file_registers_the_ids_lazily_when_gymnasium_is_imported(tmp_path):
    name, text = PTH_FILE
    (tmp_path / name).write_text(text, encoding="utf-8")
    code = _WITHOUT_HOOK + (
        f"import site; site.addsitedir({str(tmp_path)!r})\n"
        "assert '_rnql_envs_gym_hook' in sys.modules, 'the .pth line did not install the hook'\n"
        "assert 'gymnasium' not in sys.modules and 'rnql_envs' not in sys.modules\n"
        "import importlib.util\n"
        "assert importlib.util.find_spec('gymnasium') is not None\n"  # a probe (torchrl's) must not spend the hook
        "import gymnasium as gym\n"
        "assert 'rnql_envs' not in sys.modules, 'registering must not import the package'\n"
        f"expected = {ENV_IDS!r}\n"
        "for env_id, (entry_point, steps) in expected.items():\n"
        "    spec = gym.spec(env_id)\n"
        "    assert (spec.entry_point, spec.max_episode_steps) == (entry_point, steps), spec\n"
        "gym.make('RNQL/Navigation-v0').reset(seed=0)\n"
        "import rnql_envs\n"  # registers again: must be silent
        "assert 'torch' not in sys.modules\n"
    )
    result = _run("import warnings; warnings.simplefilter('error')\n" + code)
    assert result.returncode == 0, result.stderr


def test_startup_file_without_the_package_leaves_start_up_alone(tmp_path):
    # A .pth left behind after the package is gone must not print errors or break start-up.
    name, text = PTH_FILE
    (tmp_path / name).write_text(text, encoding="utf-8")
    code = (
        "import site, sys\n"  # -S: no site-packages, so no finder knows rnql_envs
        f"site.addsitedir({str(tmp_path)!r})\n"
        "assert '_rnql_envs_gym_hook' not in sys.modules\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-S", "-c", code], capture_output=True, text=True, timeout=60)
    assert (result.returncode, result.stdout, result.stderr) == (0, "ok\n", "")


def test_installed_startup_file_is_current():
    import site

    dirs = [*site.getsitepackages(), site.getusersitepackages()]
    installed = [pathlib.Path(d, PTH_FILE[0]) for d in dirs if pathlib.Path(d, PTH_FILE[0]).is_file()]
    if not installed:
        pytest.skip("rnql_envs.pth is not installed in this environment")
    for path in installed:
        assert path.read_text(encoding="utf-8") == PTH_FILE[1], f"{path} is stale: reinstall the project"


@pytest.mark.parametrize("editable", [False, True])
def test_build_py_command_writes_the_startup_file(tmp_path, editable):
    pytest.importorskip("setuptools")
    from setuptools import Command
    from setuptools.config.expand import resolve_class
    from setuptools.dist import Distribution

    class Install(Command):  # stands in for the install command that editable_wheel configures
        user_options = []

        def initialize_options(self):
            self.install_lib = None

        def finalize_options(self):
            pass

        def run(self):
            pass

    # Resolved exactly as pyproject's [tool.setuptools] cmdclass is: by path, through package-dir.
    build_py = resolve_class("rnql_envs._build.build_py", {"rnql_envs": "envs"}, ROOT)
    build_lib, wheel_root = tmp_path / "build_lib", tmp_path / "wheel"
    dist = Distribution({
        "name": "probe", "packages": ["rnql_envs"], "package_dir": {"rnql_envs": str(ROOT / "envs")},
        "cmdclass": {"build_py": build_py, "install": Install},
    })
    dist.script_name = "setup.py"
    dist.get_command_obj("install").install_lib = str(wheel_root)  # editable_wheel: the wheel's root
    cmd = dist.get_command_obj("build_py")
    cmd.build_lib = str(build_lib)
    cmd.editable_mode = editable
    cmd.ensure_finalized()
    cmd.run()
    target = (wheel_root if editable else build_lib) / PTH_FILE[0]
    assert target.read_text(encoding="utf-8") == PTH_FILE[1]
    if not editable:
        assert (build_lib / "rnql_envs" / "registration.py").is_file()
        assert str(target) in cmd.get_outputs()
