"""Register qd's Gymnasium ids as soon as Gymnasium is imported, with no `import qdcli`.

Gymnasium 1.x has no plugin entry points, so an installed package cannot add ids to
`gymnasium.make` on its own. The wheel ships `qdcli-gymnasium.pth` into site-packages; its
one line, run by `site` at every interpreter start, calls `install_at_start()`. That puts a
finder first on `sys.meta_path` which reacts only to the name "gymnasium": it takes the spec
the other finders give and wraps the loader, so that right after Gymnasium's own module has
run, `import qdcli.envs` registers the ids (`qdcli.envs.register_envs`, entry points as
strings: nothing of the envs, nor vizdoom, is imported until an env is made). Then the
finder removes itself. `QD_NO_GYM_REGISTER=1` turns it off.

Standard library only, and nothing imported at start but this module and the `qdcli`
package's two-line `__init__`: the start of every Python in the environment pays for it.
This module is `qdcli.gym_hook`, not under `qdcli/envs/`: importing anything there would run
`qdcli/envs/__init__.py`, which imports Gymnasium.
"""

# No `from __future__ import annotations`: that is one more module at every start.
import os
import sys

OPT_OUT_VAR = "QD_NO_GYM_REGISTER"
TARGET = "gymnasium"
# Marks our finder on sys.meta_path, whichever copy of this module made it (the .pth's copy
# is dropped from sys.modules, so a later import makes a second one with a new class). The
# .pth line checks it too, so that a second run of the line (Python 3.11 runs a venv's .pth
# files twice) imports nothing.
_MARK = "_qd_gymnasium_hook"


def opted_out() -> bool:
    return os.environ.get(OPT_OUT_VAR, "") not in ("", "0")


def register() -> None:
    """Register the ids: importing qdcli.envs calls its `register_envs()`."""
    if "qdcli.envs" in sys.modules:
        # Imported already (its ids are in), or being imported right now (it imports
        # Gymnasium first, which fired us): it registers at the end of its own import.
        return
    try:
        import qdcli.envs  # noqa: F401  (registers on import)
    except ModuleNotFoundError as exc:
        if exc.name != "qdcli":
            raise
        # qdcli uninstalled with its .pth left behind: nothing to register.


def _register_or_warn(warn: bool) -> None:
    """A broken qd must not break `import gymnasium`: one warning instead (none at start)."""
    try:
        register()
    except Exception as exc:
        if warn:
            import warnings

            warnings.warn(
                f"qd: the qd/ Gymnasium ids are not registered ({type(exc).__name__}: {exc});"
                f" {OPT_OUT_VAR}=1 skips this",
                RuntimeWarning,
                stacklevel=3,
            )


def installed() -> bool:
    return any(getattr(finder, _MARK, False) for finder in sys.meta_path)


def install(warn: bool = True) -> None:
    """Register now if Gymnasium is imported already, else when it is (once; idempotent)."""
    if opted_out() or installed():
        return
    if TARGET in sys.modules:
        _register_or_warn(warn)
    else:
        sys.meta_path.insert(0, GymnasiumFinder())


def install_at_start() -> None:
    """The .pth line's call. Installs, then forgets this module and the `qdcli` package
    (unless Gymnasium was there already and they are in use): at interpreter start the
    script's folder is not yet on sys.path, and a `qdcli` left in sys.modules would make a
    later `import qdcli` take the installed copy over a source tree in that folder."""
    install(warn=False)
    if not any(name.startswith("qdcli.") and name != __name__ for name in sys.modules):
        sys.modules.pop(__name__, None)
        sys.modules.pop("qdcli", None)


class GymnasiumFinder:
    """First on sys.meta_path until Gymnasium is loaded: for that one name, the spec the
    other finders give, its loader wrapped in `_RegisteringLoader`."""

    _qd_gymnasium_hook = True  # _MARK

    def __init__(self) -> None:
        self._finding = False  # another hook that asks every finder (us too) must not loop

    def find_spec(self, name, path=None, target=None):
        if name != TARGET or self._finding:
            return None
        self._finding = True
        try:
            spec = _spec_from_the_other_finders(self, name, path, target)
        finally:
            self._finding = False
        if spec is None or not hasattr(spec.loader, "exec_module"):
            return spec  # not found, or a loader we cannot wrap: Gymnasium as without us
        spec.loader = _RegisteringLoader(spec.loader, self)
        return spec


def _spec_from_the_other_finders(me, name, path, target):
    for finder in sys.meta_path:
        find_spec = getattr(finder, "find_spec", None)
        if finder is not me and find_spec is not None:
            spec = find_spec(name, path, target)
            if spec is not None:
                return spec
    return None


class _RegisteringLoader:
    """Gymnasium's own loader, plus the registration once its module has run. The wrapper
    lives only while Gymnasium loads: the module keeps its own loader as `__loader__`."""

    def __init__(self, loader, finder: GymnasiumFinder) -> None:
        self.loader = loader
        self.finder = finder

    def __getattr__(self, name):  # is_package, get_code, get_resource_reader, ...
        return getattr(self.loader, name)

    def create_module(self, spec):
        create = getattr(self.loader, "create_module", None)
        return create(spec) if create is not None else None

    def exec_module(self, module) -> None:
        module.__loader__ = self.loader
        if module.__spec__ is not None:
            module.__spec__.loader = self.loader
        self.loader.exec_module(module)  # raises as without us: then we stay for a retry
        if self.finder in sys.meta_path:
            sys.meta_path.remove(self.finder)
        _register_or_warn(warn=True)
