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


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel built from a clean copy of the tree, installed with --target (no deps:
    the test's interpreter has them)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("qdcli", "experiments", "maps"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", tmp / "dist", src],
        check=True,
        cwd=tmp,
    )
    (wheel,) = (tmp / "dist").glob("qdcli-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "qdcli/data/experiments/thesis.toml" in names
    assert "qdcli/data/maps/validation.wad" in names and "qdcli/data/maps/validation.toml" in names
    target = tmp / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", target, wheel], check=True)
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
        "(shipped: ablations, arbitrators, epsilon_study, medium, quick, thesis; or give a "
        "path to a .toml file)"
    )
    assert list(tmp_path.iterdir()) == []  # nothing written where it ran


# gymnasium.make by id, qdcli not imported by hand: Gymnasium 1.x has no plugin entry
# points, the "module:id" form imports the registering package.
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
