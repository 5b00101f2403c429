"""The one low-level place that creates a vizdoom.DoomGame, and map validation.

`create_game` builds a headless, HUD-less engine on one of our PWADs with the
project's buttons and game variables; the game session (session.py) builds on it.
`check_map` loads a WAD in a child process first, because a broken DECORATE lump
kills the loading process with a segfault inside init() (docs/engine.md). Both read the
WAD's directory before any engine starts (`wad.check_map_lump`), and every engine is
guarded so that it dies with the process that started it (`engine_guard`).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import vizdoom

from qdcli import config, observation
from qdcli.errors import QdError
from qdcli.world.decorate import SHOT_COUNTER_SLOT
from qdcli.world.engine_guard import engine_start, guard_engines
from qdcli.world.wad import check_map_lump

SHOTS_VARIABLE = f"AMMO{SHOT_COUNTER_SLOT}"
"""Shots fired this episode: our maps' shot counter, read as the ammo of its weapon slot."""


def engine_variable(name: str) -> str:
    """The ViZDoom GameVariable of an observation.GAME_VARIABLES row's `engine` name."""
    return SHOTS_VARIABLE if name == "SHOT_COUNTER" else name


AGENT_VARIABLES = tuple(engine_variable(v.engine) for v in observation.GAME_VARIABLES)
"""The engine variables of observation.GAME_VARIABLES, in its order."""

GAME_VARIABLES = (*AGENT_VARIABLES, "SELECTED_WEAPON", "DEAD", "ITEMCOUNT")
"""Game variables every game reports, in this order (`game.get_state().game_variables`):
the agent's, then those the engine checks read."""

CHECK_TICS = 10
"""Tics a child process runs a map for in `check_map` (spawners and tickers act at tic 0-1)."""


def cache_dir() -> Path:
    """Where the engine ini and map-check stamps live: $QD_CACHE_DIR, else ~/.cache/qd.

    Keeps `_vizdoom.ini` and `_vizdoom/` out of the current directory.
    """
    root = os.environ.get("QD_CACHE_DIR") or Path.home() / ".cache" / "qd"
    path = Path(root)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.gettempdir()) / f"qd-{os.getuid()}"
        path.mkdir(parents=True, exist_ok=True)
    return path


def freedoom_wad() -> Path:
    """The freedoom2.wad shipped inside the vizdoom package (the game data)."""
    path = Path(vizdoom.__file__).parent / "freedoom2.wad"
    if not path.is_file():
        raise QdError(f"{path}: freedoom2.wad missing from the vizdoom package")
    return path


def _headless_game(
    wad: str | Path, lump: str, resolution: str, screen_format, *, hud: bool
) -> vizdoom.DoomGame:
    """An un-initialised DoomGame on `wad`'s `lump`: hidden window, no sound, the ini in
    the cache dir, decorations that cost time and carry no information off."""
    wad = Path(wad)
    if not wad.is_file():
        raise QdError(f"{wad}: map WAD not found")
    check_map_lump(wad, lump)  # else the engine would play the IWAD's MAP01 instead
    guard_engines()  # the engine this game starts dies with this process
    try:
        res = getattr(vizdoom.ScreenResolution, resolution)
    except AttributeError as err:
        raise QdError(f"unknown engine setting: {err}") from None
    game = vizdoom.DoomGame()
    game.set_doom_config_path(str(cache_dir() / "_vizdoom.ini"))
    game.set_doom_game_path(str(freedoom_wad()))
    game.set_doom_scenario_path(str(wad))
    game.set_doom_map(lump.lower())
    game.set_screen_resolution(res)
    game.set_screen_format(screen_format)
    game.set_window_visible(False)
    game.set_render_hud(hud)
    game.set_render_crosshair(False)
    game.set_render_weapon(True)
    game.set_render_decals(False)
    game.set_render_particles(False)
    game.set_render_messages(False)
    game.set_render_corpses(True)
    game.set_sound_enabled(False)
    game.set_mode(vizdoom.Mode.PLAYER)
    return game


def create_game(
    wad: str | Path,
    lump: str = "MAP01",
    *,
    buttons: Sequence[str] = config.BUTTONS,
    resolution: str = "RES_160X120",
    depth: bool = False,
    labels: bool = False,
    objects: bool = False,
    episode_start_time: int = 10,
    timeout_tics: int | None = None,
    seed: int | None = None,
    args: Sequence[str] = (),
    core: int | None = None,
    log_path: str | Path | None = None,
    rgb: bool = False,
) -> vizdoom.DoomGame:
    """Create and init() a headless engine on `wad`'s map `lump`.

    buttons: binary button names, in action-index order. resolution: a
    vizdoom.ScreenResolution name. episode_start_time: tics skipped at episode start
    (inputs are ignored in tics 2-8). timeout_tics: engine episode timeout (None = none).
    seed: engine RNG seed, set before init(). args: extra engine arguments such as
    "+sv_cheats 1". core: pin this process (and the engine it starts) to one CPU core,
    2-4x faster on a shared machine. log_path: engine log file (`+logfile`).
    rgb: an RGB24 screen (H, W, 3) for pixel observers; else GRAY8 (nobody reads it).
    Game variables are GAME_VARIABLES, in that order.
    """
    try:
        button_ids = [getattr(vizdoom.Button, b) for b in buttons]
    except AttributeError as err:
        raise QdError(f"unknown engine setting: {err}") from None
    screen_format = vizdoom.ScreenFormat.RGB24 if rgb else vizdoom.ScreenFormat.GRAY8
    game = _headless_game(wad, lump, resolution, screen_format, hud=False)
    game.set_depth_buffer_enabled(depth)
    game.set_labels_buffer_enabled(labels)
    game.set_objects_info_enabled(objects)
    game.set_available_buttons(button_ids)
    game.set_available_game_variables([getattr(vizdoom.GameVariable, v) for v in GAME_VARIABLES])
    game.set_episode_start_time(episode_start_time)
    if timeout_tics is not None:
        game.set_episode_timeout(timeout_tics)
    if log_path is not None:
        game.add_game_args(f"+logfile {log_path}")
    for arg in args:
        game.add_game_args(arg)
    if seed is not None:
        game.set_seed(seed)
    if core is not None:
        os.sched_setaffinity(0, {core})
    with engine_start():  # the owner's mark reaches the engine's environment only
        game.init()
    return game


# The child process of check_map: loads the map, runs a few tics, exits 0.
_CHECK_SCRIPT = """
import sys
from qdcli.world.engine import create_game, CHECK_TICS
game = create_game(sys.argv[1], sys.argv[2], log_path=sys.argv[3], objects=True)
game.new_episode()
for _ in range(CHECK_TICS):
    if game.is_episode_finished():
        break
    game.advance_action(1)
game.close()
"""

# Engine log lines that say why a map was refused, most specific first.
_REASON_MARKERS = (
    "not found",
    "Script error",
    "Unknown",
    "unknown",
    "Expected",
    "expected",
    "error",
    "Error",
    "Bad",
    "Invalid",
    "invalid",
)


def _log_reason(log: str, returncode: int) -> str:
    """The first engine log line that explains a failure, else where the engine died.

    Some DECORATE errors (an unknown action function) segfault before the engine
    logs anything; then the last log line names the loading phase it died in.
    """
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    for marker in _REASON_MARKERS:
        for ln in lines:
            if marker in ln:
                return ln
    last = lines[-1] if lines else "no engine log"
    how = f"crashed (signal {-returncode})" if returncode < 0 else f"exited {returncode}"
    return f"{how} at '{last}'"


def check_map(wad: str | Path, lump: str = "MAP01", *, timeout_s: float = 60) -> None:
    """Load `wad`'s map `lump` in a child process; raise QdError if the engine refuses it.

    The error is one line naming the wad and the engine log's reason. A success is
    remembered per WAD content hash (cache_dir()/checked/), so repeated checks are free.
    """
    wad = Path(wad)
    if not wad.is_file():
        raise QdError(f"{wad}: map WAD not found")
    check_map_lump(wad, lump)
    digest = hashlib.sha256(wad.read_bytes() + lump.upper().encode()).hexdigest()
    stamp = cache_dir() / "checked" / digest
    if stamp.exists():
        return
    with tempfile.TemporaryDirectory(prefix="qd-check-") as tmp:
        log_path = Path(tmp) / "engine.log"
        try:
            proc = subprocess.run(
                [sys.executable, "-c", _CHECK_SCRIPT, str(wad.resolve()), lump, str(log_path)],
                cwd=tmp,  # a crash writes vizdoom-crash.log into the cwd: keep it in tmp
                capture_output=True,
                text=True,
                timeout=timeout_s,
            )
        except subprocess.TimeoutExpired:
            raise QdError(f"{wad}: engine did not load the map within {timeout_s:g} s") from None
        if proc.returncode != 0:
            log = log_path.read_text(errors="replace") if log_path.exists() else ""
            reason = _log_reason(log + "\n" + proc.stderr, proc.returncode)
            raise QdError(f"{wad}: engine refused the map: {reason}")
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(f"{wad} {lump}\n")


def create_replay_game(
    wad: str | Path,
    lump: str = "MAP01",
    *,
    resolution: str = "RES_320X240",
    hud: bool = True,
) -> vizdoom.DoomGame:
    """Create and init() a headless engine that replays demos of `wad`'s map `lump`.

    Screens are RGB24 (H, W, 3) at `resolution` (a vizdoom.ScreenResolution name;
    rendering does not change the simulation, so any resolution replays any demo).
    hud: draw the status bar (health, shells, armor), useful in a video. No buttons
    or game variables: a replay only reads the demo's inputs (docs/engine.md "Recording").
    """
    game = _headless_game(wad, lump, resolution, vizdoom.ScreenFormat.RGB24, hud=hud)
    with engine_start():
        game.init()
    return game
