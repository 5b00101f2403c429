"""The package as a user gets it: a wheel, installed away from the source tree, runs
from an empty folder with its configs and maps as package data."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

from qdcli.envs import MAP_NAMES

REPO = Path(__file__).resolve().parents[1]


def test_every_code_package_is_listed_for_the_wheel():
    listed = set(
        tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    on_disk = {
        ".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "qdcli").rglob("__init__.py")
    }
    assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"
    assert {"qdcli.data.experiments", "qdcli.data.maps"} <= listed


_PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
PTH = "qdcli-gymnasium.pth"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a clean copy of the tree."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", PTH, "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("qdcli", "experiments", "maps"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run(
        [*_PIP, "wheel", "--no-deps", "--no-build-isolation", "-w", tmp / "dist", src],
        check=True,
        cwd=tmp,
    )
    (built,) = (tmp / "dist").glob("qdcli-*.whl")
    names = set(zipfile.ZipFile(built).namelist())
    assert "qdcli/data/experiments/thesis.toml" in names
    assert "qdcli/data/maps/validation.wad" in names and "qdcli/data/maps/validation.toml" in names
    assert PTH in names  # at the root: site-packages
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """The wheel installed with --target (no deps: the test's interpreter has them)."""
    target = tmp_path_factory.mktemp("install") / "site"
    subprocess.run([*_PIP, "install", "--no-deps", "--target", target, wheel], check=True)
    return target


def _qd(target: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """`python -S -m qdcli ARGS` in `cwd` (see `_python`)."""
    return _python(target, cwd, "-m", "qdcli", *args)


def _python(target: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """`python -S ARGS` in `cwd`: -S skips site-packages' .pth files, so the editable
    install of the source tree is invisible; PYTHONPATH gives the wheel's copy first,
    then this interpreter's third-party packages."""
    env = dict(os.environ, PYTHONPATH=f"{target}{os.pathsep}{sysconfig.get_paths()['purelib']}")
    env.pop("PYTHONSAFEPATH", None)
    return subprocess.run(
        [sys.executable, "-S", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.wheel
def test_the_wheel_runs_from_an_empty_folder(installed, tmp_path):
    where = _qd(installed, tmp_path, "--version")
    assert where.returncode == 0, where.stderr
    assert where.stdout.strip() == "qd 0.1.0"

    shown = _qd(installed, tmp_path, "config", "show", "--config", "quick", "--toml")
    assert shown.returncode == 0, shown.stderr
    # The shipped config plays the shipped WADs, inside the installed package.
    assert f'wad = "{installed / "qdcli" / "data" / "maps" / "validation.wad"}"' in shown.stdout
    assert str(REPO) not in shown.stdout

    listed = _qd(installed, tmp_path, "maps", "list")
    assert listed.returncode == 0, listed.stderr
    assert "validation" in listed.stdout and "6 at start, then 1 every 150 tics" in listed.stdout

    bad = _qd(installed, tmp_path, "config", "show", "--config", "thesis2")
    assert bad.returncode == 2
    assert bad.stderr.strip() == (
        "qd: error: 'thesis2': no such config file or shipped config "
        "(shipped: ablations, arbitrators, beyond, epsilon_study, medium, projectile, quick, "
        "thesis; or give a path to a .toml file)"
    )
    assert list(tmp_path.iterdir()) == []  # nothing written where it ran


# gymnasium.make by id, qdcli not imported by hand, and without the .pth hook (-S): the
# "module:id" form imports the registering package.
_GYM_MAKE = """
import sys
import gymnasium as gym
assert "qdcli" not in sys.modules
env = gym.make("qdcli.envs:qd/Validation-v0")
mo = gym.make("qd/Validation-mo-v0")  # registered by the import above
obs, info = env.reset(seed=0)
_, r, *_ = env.step(0)
mo.reset(seed=0)
_, v, *_ = mo.step(0)
print(sys.modules["qdcli"].__file__.startswith(sys.argv[1]), obs.shape[0], type(r).__name__)
print(v.shape, v.dtype, mo.unwrapped.reward_space.shape)
env.close(); mo.close()
"""


@pytest.mark.engine
def test_the_wheel_makes_the_gymnasium_environments(installed, tmp_path):
    made = _python(installed, tmp_path, "-c", _GYM_MAKE, str(installed))
    assert made.returncode == 0, made.stderr
    assert made.stdout.split("\n")[:2] == ["True 330 float", "(5,) float32 (5,)"]
    assert list(tmp_path.iterdir()) == []


# The .pth hook (qdcli/gym_hook.py) needs a real site-packages, which site runs the .pth
# files of: a venv of its own, the wheel pip-installed in it.


def _venv_with(wheel: Path, where: Path) -> Path:
    """A new venv at `where` with the wheel installed (no deps: a path line gives it this
    interpreter's third-party packages, whose .pth files, among them the editable install
    of the source tree, it does not run); its site-packages."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", where], check=True)
    (site,) = (where / "lib").glob("python3*/site-packages")
    (site / "00-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [*_PIP, "--python", where / "bin" / "python", "install", "--no-deps", wheel], check=True
    )
    return site


@pytest.fixture(scope="module")
def venv_site(wheel, tmp_path_factory) -> Path:
    return _venv_with(wheel, tmp_path_factory.mktemp("venv") / "venv")


def _venv_python(site: Path, cwd: Path, code: str, **env: str) -> subprocess.CompletedProcess:
    """`python -c CODE` of the venv whose site-packages is `site`, in `cwd`."""
    python = site.parents[2] / "bin" / "python"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "QD_NO_GYM_REGISTER")}
    return subprocess.run(
        [python, "-c", code, str(site)],
        cwd=cwd,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


_REGISTERED = """
import sys
started_with = sorted(m for m in sys.modules if m.startswith("qdcli"))
import gymnasium as gym
print(started_with, len([i for i in gym.registry if i.startswith("qd/")]),
      any(m in sys.modules for m in ("vizdoom", "qdcli.envs.doom_env", "qdcli.envs.mo")),
      sys.modules["qdcli"].__file__.startswith(sys.argv[1]) if "qdcli" in sys.modules else None)
"""
_UNKNOWN_ID = """
try:
    gym.make("qd/Validation-v0", disable_env_checker=True).close()
except gym.error.Error as e:
    print(type(e).__name__)
"""


@pytest.mark.wheel
def test_the_wheel_installs_the_gymnasium_hook(venv_site, tmp_path):
    assert (venv_site / PTH).read_bytes() == (REPO / PTH).read_bytes()
    started = _venv_python(venv_site, tmp_path, "pass")
    assert (started.returncode, started.stdout, started.stderr) == (0, "", "")

    # import gymnasium registers the 14 ids, from the installed qdcli, imports no env
    registered = _venv_python(venv_site, tmp_path, _REGISTERED)
    assert registered.returncode == 0, registered.stderr
    assert registered.stdout == f"[] {2 * len(MAP_NAMES)} False True\n"  # two ids per map

    off = _venv_python(venv_site, tmp_path, _REGISTERED + _UNKNOWN_ID, QD_NO_GYM_REGISTER="1")
    assert off.returncode == 0, off.stderr
    assert off.stdout == "[] 0 False None\nNamespaceNotFound\n"
    assert list(tmp_path.iterdir()) == []


# gymnasium.make by id, and no qdcli import: the hook registered the ids.
_GYM_MAKE_BY_ID = """
import gymnasium as gym
env = gym.make("qd/Validation-v0")
obs, info = env.reset(seed=0)
_, r, *_ = env.step(0)
print(obs.shape[0], type(r).__name__)
env.close()
"""
_MO_MAKE_BY_ID = """
import mo_gymnasium as mo_gym  # imports gymnasium: the hook fires inside
mo = mo_gym.make("qd/Validation-mo-v0")
mo.reset(seed=0)
_, v, *_ = mo.step(0)
print(v.shape, v.dtype, mo.unwrapped.reward_space.shape)
mo.close()
"""


@pytest.mark.engine
def test_gymnasium_makes_the_qd_envs_with_no_qdcli_import(venv_site, tmp_path):
    made = _venv_python(venv_site, tmp_path, _GYM_MAKE_BY_ID)
    assert made.returncode == 0, made.stderr
    assert made.stdout == "330 float\n"
    mo = _venv_python(venv_site, tmp_path, _MO_MAKE_BY_ID)
    assert mo.returncode == 0, mo.stderr
    assert mo.stdout.splitlines()[-1] == "(5,) float32 (5,)"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.engine
def test_gymnasium_imported_before_the_hook_installs(venv_site, tmp_path):
    # A .pth run before ours imports gymnasium: the hook registers as it installs.
    first = venv_site / "01-import-gymnasium.pth"
    first.write_text("import gymnasium\n")
    try:
        made = _venv_python(venv_site, tmp_path, _GYM_MAKE_BY_ID)
    finally:
        first.unlink()
    assert made.returncode == 0, made.stderr
    assert made.stdout == "330 float\n"


@pytest.mark.wheel
def test_pip_uninstall_removes_the_hook_and_a_left_one_is_silent(wheel, tmp_path):
    site = _venv_with(wheel, tmp_path / "venv")
    python = site.parents[2] / "bin" / "python"
    assert (site / PTH).is_file()
    subprocess.run([*_PIP, "--python", python, "uninstall", "-y", "qdcli"], check=True)
    assert not (site / PTH).exists() and not (site / "qdcli").exists()

    shutil.copy(REPO / PTH, site / PTH)  # as if left behind
    left = _venv_python(site, tmp_path, _REGISTERED + _UNKNOWN_ID)
    assert left.returncode == 0, left.stderr
    assert (left.stdout, left.stderr) == ("[] 0 False None\nNamespaceNotFound\n", "")
