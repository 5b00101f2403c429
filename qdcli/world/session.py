"""The game session: one ViZDoom game on one map, speaking Observations.

This and engine.py are the only files that touch vizdoom. Everything a session hands
out is plain numpy data (observation.py), so features, modules, the agent and the
runner are tested without the engine.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path

import numpy as np
import vizdoom as vzd

from qdcli.config import Config, DistanceGrid, GameConfig, MapConfig, ObjectGrid
from qdcli.data import data_root
from qdcli.errors import EngineCrash, QdError
from qdcli.observation import (
    ANGLE,
    GAME_VARIABLES,
    KIND_BY_ACTOR,
    SHELLS,
    Observation,
    VisibleObjects,
    X,
    Y,
    observation,
    visible_objects,
)
from qdcli.world import engine
from qdcli.world.engine_state import (
    NO_DEPTH,
    NO_ROWS,
    depth_rays,
    new_memory,
    object_geometry,
    remember,
)

# The game variables we read, in observation.VARIABLES's order (engine.create_game
# registers them).
_VARS = engine.AGENT_VARIABLES

# docs/engine.md: the depth buffer holds perpendicular distance / 7.2 map units (uint8).
DEPTH_UNITS_PER_VALUE = 7.2
# uint8 depth value -> float32 map units, exactly `value.astype(float32) * 7.2`.
DEPTH_LUT = np.arange(256).astype(np.float32) * DEPTH_UNITS_PER_VALUE
# Engine actor name -> Kind code as a plain int (cheaper to collect than the enum).
_KIND_CODE = {name: int(kind) for name, kind in KIND_BY_ACTOR.items()}
_kind_code = _KIND_CODE.get


def episode_seed(run_seed: int, stream: str, index: int) -> int:
    """The engine seed of episode `index` of a stream ("train", "eval") of a run seed.

    A pure function of its arguments, so episode k of seed s is the same episode
    wherever and whenever it is played (resume, another worker, another backend).
    """
    ss = np.random.SeedSequence([run_seed, _stream_id(stream), index])
    return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


def _stream_id(stream: str) -> int:
    return int.from_bytes(stream.encode()[:8].ljust(8, b"\0"), "little")


@dataclass(frozen=True)
class RaySpec:
    """Depth samples: `rays` columns evenly spread across one screen row."""

    rays: int
    row: float  # fraction of screen height from the top


def ray_spec(cfg: Config) -> RaySpec | None:
    """The depth rays a config's sessions sample: those of its distance-grid modules
    (which must agree), or none (no depth buffer) when it has none."""
    specs = {
        (m.grid.rays, m.grid.row) for m in cfg.modules.values() if isinstance(m.grid, DistanceGrid)
    }
    if len(specs) > 1:
        raise QdError(f"{cfg.source}: distance-grid modules must share rays and row, got {specs}")
    return RaySpec(*specs.pop()) if specs else None


def memory_steps(cfg: Config) -> int:
    """How many steps a config's sessions remember objects out of view: the longest memory
    of its object-grid modules (0: no memory)."""
    return max(
        (m.grid.memory_steps for m in cfg.modules.values() if isinstance(m.grid, ObjectGrid)),
        default=0,
    )


def resolve_wad(map_cfg: MapConfig) -> Path:
    """The map's WAD file. A config file anchors relative paths at load time; a relative
    one left (a config built from a dict) is relative to the shipped data's root."""
    wad = Path(map_cfg.wad)
    return wad if wad.is_absolute() else data_root() / wad


class GameSession:
    """One engine instance playing one map.

    `new_episode(seed)` and `step(action)` return Observations; the terminal one has
    `done=True` and `end_reason` set from the map's rules (death, timeout, the map's
    own exit when all items/enemies are gone, or running out of shells).
    """

    def __init__(
        self,
        map_cfg: MapConfig,
        game_cfg: GameConfig,
        *,
        rays: RaySpec | None = None,
        core: int | None = None,
        labels: bool = True,
        extra_args: tuple[str, ...] = (),
        record_dir: Path | None = None,
        screen: bool = False,
        memory: int = 0,
    ) -> None:
        self.map = map_cfg
        self.game_cfg = game_cfg
        self.frameskip = game_cfg.frameskip
        self._rays = rays
        self._core = core
        self._labels = labels
        self._extra_args = extra_args
        self._screen = screen  # RGB24 frames for `screen()` (pixel observers)
        self._half_fov = game_cfg.fov / 2
        # The object memory (engine_state.remember): objects seen in the last `memory`
        # steps, kept while out of view; (memory steps, half the fov as the grids'
        # float32) are the compiled step's `memory_rule`.
        self.memory = new_memory() if memory else np.zeros((0, NO_ROWS.shape[1]))
        self.memory_rule = np.array([memory, float(np.float32(self._half_fov))])
        self._remembered_at = -1  # the step whose view the memory holds
        self._actions = [
            [i == a for i in range(len(game_cfg.actions))] for a in range(len(game_cfg.actions))
        ]
        self._game: vzd.DoomGame | None = None
        self._start()
        self._step = 0

    @classmethod
    def from_config(cls, cfg: Config, map_cfg: MapConfig, *, core: int | None = None):
        """The session training, evaluation and bench play `map_cfg` in (the session
        factory: `qd bench` passes a subclass that records what it plays)."""
        return cls(map_cfg, cfg.game, rays=ray_spec(cfg), core=core, memory=memory_steps(cfg))

    # -- lifecycle -------------------------------------------------------------------

    def _start(self) -> None:
        wad = resolve_wad(self.map)
        if not wad.is_file():
            raise QdError(f"map {self.map.name!r}: no such WAD {wad}")
        # A broken DECORATE segfaults the engine inside init(): try it in a child
        # process first (cached per WAD content, so this is free after the first time).
        engine.check_map(wad, self.map.lump)
        try:
            self._game = engine.create_game(
                wad,
                self.map.lump,
                buttons=self.game_cfg.actions,
                resolution=self.game_cfg.resolution,
                depth=self._rays is not None,
                labels=self._labels,
                objects=False,
                episode_start_time=self.game_cfg.episode_start_time,
                timeout_tics=self.map.timeout,
                args=self._extra_args,
                core=self._core,
                rgb=self._screen,
            )
        except vzd.ViZDoomErrorException as err:
            raise EngineCrash(f"map {self.map.name!r}: engine failed to start ({err})") from None
        names = [str(v).split(".")[-1] for v in self._game.get_available_game_variables()]
        missing = [v for v in _VARS if v not in names]
        if missing:
            raise QdError(f"engine session lacks game variables {missing}")
        self.var_index = np.array([names.index(v) for v in _VARS], np.int64)
        self._pick_vars = itemgetter(*self.var_index.tolist())
        self.ends_on_no_ammo = "no_ammo" in self.map.ends_on
        self._screen_shape = (self._game.get_screen_height(), self._game.get_screen_width())
        if self._rays:
            self.ray_pixels = _ray_pixels(self._rays, *self._screen_shape)
        else:
            self.ray_pixels = np.zeros(0, np.int64)

    def restart(self) -> None:
        """After an engine crash: a fresh engine on the same map."""
        self.close()
        self._start()

    def close(self) -> None:
        if self._game is not None:
            try:
                self._game.close()
            finally:
                self._game = None

    def __enter__(self) -> GameSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def game(self) -> vzd.DoomGame:
        """The raw engine, for tests and console commands (cheats)."""
        assert self._game is not None, "session is closed"
        return self._game

    # -- playing ---------------------------------------------------------------------

    def new_episode(self, seed: int, record: Path | None = None) -> Observation:
        """Start an episode with engine seed `seed` (docs/engine.md: set before each episode)."""
        g = self.game
        try:
            g.set_seed(int(seed))
            g.new_episode(str(record) if record else "")
        except vzd.ViZDoomErrorException as err:
            raise EngineCrash(
                f"engine crashed starting an episode on {self.map.name}: {err}"
            ) from None
        self._step = 0
        self.memory[:] = 0.0
        self._remembered_at = -1
        return self.observe()

    def step(self, action: int) -> Observation:
        """Hold button `action` for `frameskip` tics and observe the result."""
        self._act(action)
        return self.observe()

    def step_state(self, action: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """`step` for the compiled training step: the state as `read_state` gives it, or None
        once the episode has ended (then `observe()` gives the terminal observation)."""
        game = self._game
        try:  # `_act` inline: a cold call less a step
            game.make_action(self._actions[action], self.frameskip)
        except vzd.ViZDoomErrorException as err:
            raise EngineCrash(f"engine crashed on {self.map.name}: {err}") from None
        self._step += 1
        state = game.get_state()
        return None if state is None else self.read_state(state)

    def _act(self, action: int) -> None:
        try:
            self._game.make_action(self._actions[action], self.frameskip)
        except vzd.ViZDoomErrorException as err:
            raise EngineCrash(f"engine crashed on {self.map.name}: {err}") from None
        self._step += 1

    def episode_tic(self) -> int:
        """Tics played in the current episode (the engine's episode time)."""
        return int(self.game.get_episode_time())

    def screen(self) -> np.ndarray | None:
        """The current frame, (H, W, 3) uint8 RGB with `screen=True`, else (H, W) gray;
        None once the episode has ended."""
        state = self.game.get_state()
        return None if state is None else state.screen_buffer

    def observe(self) -> Observation:
        """The observation of the current engine state: what step() returns after its
        action (public for `qd bench`, which times it apart from the engine's step)."""
        state = self._game.get_state()
        if state is None:
            return self._terminal(self._end_reason())
        variables, rows, depth = self.read_state(state)
        values = [
            int(x) if integer else x
            for x, integer in zip(self._pick_vars(variables.tolist()), _INTEGER, strict=True)
        ]
        done = self.ends_on_no_ammo and values[SHELLS] <= 0
        if self.memory.shape[0]:
            rows = self._remember(rows, values[X], values[Y], values[ANGLE])
        objects = (
            visible_objects(*object_geometry(rows, values[X], values[Y], values[ANGLE]))
            if rows.shape[0]
            else _NO_OBJECTS
        )
        rays = _NO_RAYS
        if self._rays:
            # uint8 depth: a table lookup gives the same float32 values in fewer calls.
            rays = (
                depth_rays(depth, self.ray_pixels, DEPTH_LUT)
                if depth.dtype == np.uint8
                else depth.take(self.ray_pixels).astype(np.float32) * DEPTH_UNITS_PER_VALUE
            )
        return observation(self._step, *values, objects, rays, done, "no_ammo" if done else None)

    def _remember(self, rows: np.ndarray, x: float, y: float, angle: float) -> np.ndarray:
        """The rows in view plus those the memory keeps, once per step (observing the same
        step again gives the same rows: the compiled step's engine_step remembers in its
        own call)."""
        if self._remembered_at != self._step:
            keep, half_fov = self.memory_rule.tolist()
            self._seen = remember(self.memory, rows, x, y, angle, half_fov, keep)
            self._remembered_at = self._step
        return self._seen

    def depth_like(self) -> np.ndarray:
        """A blank depth buffer of this session's shape and type."""
        return np.zeros(self._screen_shape, np.uint8)

    def read_state(self, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(the game variables in engine order (`var_index` picks ours), label rows
        (engine_state.ROW_COLUMNS, age 0) of the objects we know, the depth buffer or
        NO_DEPTH): what engine_state's kernels read. No helper calls: this runs ~3000
        times a second, right after the engine's step, where every Python call is a cold
        one."""
        rows = NO_ROWS
        if self._labels:
            known = None
            for label in state.labels:
                kind = _kind_code(label.object_name)
                if kind is None:  # the player's own weapon sprite, dead monsters, decor
                    continue
                if known is None:
                    known = []
                known.append((kind, label.object_position_x, label.object_position_y,
                              label.object_velocity_x, label.object_velocity_y, 0.0))  # fmt: skip
            if known is not None:
                rows = np.array(known, np.float64)
        return state.game_variables, rows, state.depth_buffer if self._rays else NO_DEPTH

    def _terminal(self, reason: str) -> Observation:
        g = self.game
        values = {
            v.name: int(x) if v.integer else x
            for v, name in zip(GAME_VARIABLES, _VARS, strict=True)
            for x in (g.get_game_variable(getattr(vzd.GameVariable, name)),)
        }
        return Observation(step=self._step, **values, done=True, end_reason=reason)

    def _end_reason(self) -> str:
        g = self.game
        if g.is_player_dead():
            return "death"
        if self.map.timeout and g.get_episode_time() >= self.map.timeout:
            return "timeout"
        # The map ended itself (its DECORATE ticker ran Exit_Normal).
        for reason in ("all_items", "all_enemies"):
            if reason in self.map.ends_on:
                return reason
        return "timeout"


def _ray_pixels(spec: RaySpec, h: int, w: int) -> np.ndarray:
    """Flat indices into an (h, w) depth buffer of the rays: ray i looks through the
    centre of the i-th of `rays` equal slices of the screen row."""
    row = min(h - 1, int(spec.row * h))
    cols = ((np.arange(spec.rays) + 0.5) * w / spec.rays).astype(np.int64)
    return row * w + cols


_NO_OBJECTS = VisibleObjects.empty()
_INTEGER = tuple(v.integer for v in GAME_VARIABLES)
_NO_RAYS = np.zeros(0, np.float32)
