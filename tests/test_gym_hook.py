"""qdcli/gym_hook.py, the hook that registers the qd/ ids when Gymnasium is imported, in
fresh interpreters without site's .pth files (-S), so each case starts with no hook and no
Gymnasium; the engine is not needed (registering imports none of the envs)."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

from qdcli.envs import MAP_NAMES

REPO = Path(__file__).resolve().parents[1]
PTH = REPO / "qdcli-gymnasium.pth"
N_IDS = 2 * len(MAP_NAMES)  # a plain and a multi-objective env per shipped map

# What each case prints at its end: the qd/ ids registered, our finders on sys.meta_path,
# and whether any env module or the engine was imported.
_REPORT = """
import sys
gym = sys.modules.get("gymnasium")
ids = sorted(i for i in gym.registry if i.startswith("qd/")) if gym else None
print(len(ids) if ids is not None else "no gymnasium",
      sum(type(f).__name__ == "GymnasiumFinder" for f in sys.meta_path),
      any(m in sys.modules for m in ("vizdoom", "qdcli.envs.doom_env", "qdcli.envs.mo")))
"""


def _fresh_python(code: str, *, source_tree: bool = True, **env: str) -> list[str]:
    """`code` then _REPORT in `python -S`, the source tree importable (or not); its
    stdout lines (it must exit 0, stderr empty)."""
    path = [str(REPO)] if source_tree else []
    environ = {k: v for k, v in os.environ.items() if k != "QD_NO_GYM_REGISTER"}
    environ.update(env, PYTHONPATH=os.pathsep.join([*path, sysconfig.get_paths()["purelib"]]))
    done = subprocess.run(
        [sys.executable, "-S", "-c", code + _REPORT],
        cwd=REPO.parent,
        env=environ,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    return done.stdout.splitlines()


def test_the_ids_are_registered_when_gymnasium_is_imported():
    lines = _fresh_python(
        """
import sys, json
import qdcli.gym_hook as hook
hook.install(); hook.install()
print(sum(type(f).__name__ == "GymnasiumFinder" for f in sys.meta_path),
      type(sys.meta_path[0]).__name__)
import importlib.util
importlib.util.find_spec("gymnasium")  # a look, not an import: the hook stays
import gymnasium.spaces  # the package first, through the hook
from qdcli.envs import ENV_IDS, MO_ENV_IDS
print(sorted(i for i in gymnasium.registry if i.startswith("qd/"))
      == sorted([*ENV_IDS.values(), *MO_ENV_IDS.values()]),
      type(gymnasium.__loader__).__name__, type(gymnasium.__spec__.loader).__name__)
"""
    )
    ids = f"{N_IDS} 0 False"
    assert lines == ["1 GymnasiumFinder", "True SourceFileLoader SourceFileLoader", ids]


def test_gymnasium_imported_before_the_hook_installs_registers_at_once():
    lines = _fresh_python("import gymnasium, qdcli.gym_hook as h\nh.install()")
    assert lines == [f"{N_IDS} 0 False"]


def test_importing_qdcli_envs_first_fires_the_hook_inside_its_own_import():
    # qdcli.envs imports gymnasium before it defines register_envs(): the hook must leave
    # the registering to it, not fail on the half-imported module.
    lines = _fresh_python("import qdcli.gym_hook as h\nh.install()\nimport qdcli.envs")
    assert lines == [f"{N_IDS} 0 False"]


def test_the_opt_out_variable_leaves_gymnasium_alone():
    code = "import qdcli.gym_hook as h\nh.install()\nimport gymnasium"
    assert _fresh_python(code, QD_NO_GYM_REGISTER="1") == ["0 0 False"]
    assert _fresh_python(code, QD_NO_GYM_REGISTER="0") == [f"{N_IDS} 0 False"]


def test_a_broken_qd_warns_and_gymnasium_still_imports():
    lines = _fresh_python(
        """
import sys, warnings
import qdcli.gym_hook as h
h.install()
class Broken:  # importing qdcli.envs now fails, as a broken install's would
    def find_spec(self, name, path=None, target=None):
        if name == "qdcli.envs":
            raise ImportError("broken")
sys.meta_path.insert(0, Broken())
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import gymnasium
print([str(w.message).split(" (")[0] for w in caught])
"""
    )
    assert lines == ["['qd: the qd/ Gymnasium ids are not registered']", "0 0 False"]


def _pth_line() -> str:
    (line,) = [ln for ln in PTH.read_text().splitlines() if ln.startswith("import ")]
    return line


def test_the_pth_line_installs_the_hook_and_leaves_no_qdcli_imported():
    lines = _fresh_python(
        f"exec({_pth_line()!r})\n"
        "print(sorted(m for m in sys.modules if m.startswith('qdcli')))\n"
        "import gymnasium"
    )
    assert lines == ["[]", f"{N_IDS} 0 False"]


def test_the_pth_line_is_silent_without_qdcli():
    # qdcli uninstalled, its .pth left behind: nothing happens, nothing printed.
    lines = _fresh_python(f"exec({_pth_line()!r})\nimport gymnasium", source_tree=False)
    assert lines == ["0 0 False"]


def test_the_pth_is_one_import_line_and_comments():
    lines = PTH.read_text().splitlines()
    assert all(ln.startswith(("#", "import ")) for ln in lines)
    assert sum(ln.startswith("import ") for ln in lines) == 1
