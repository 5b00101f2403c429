"""Experiment configuration: the thesis numbers, validation errors, overrides, round trips
and `qd config show`."""

from __future__ import annotations

import re
import tomllib
from dataclasses import replace
from pathlib import Path

import pytest
import tomli_w
from thesis_names import MAP_NAMES, MODULE_NAMES
from typer.testing import CliRunner

from qdcli.agent.weights import module_fingerprint
from qdcli.cli.app import app
from qdcli.config import (
    BINARY_BUTTONS,
    BUTTONS,
    METHOD_NAMES,
    RESOLUTIONS,
    DistanceGrid,
    IgnoreRule,
    ObjectGrid,
    Priority,
    Schedule,
    config_from_dict,
    config_to_dict,
    dump_config,
    load_config,
    override,
)
from qdcli.errors import QdError

REPO = Path(__file__).resolve().parents[1]
THESIS = REPO / "experiments" / "thesis.toml"
QUICK = REPO / "experiments" / "quick.toml"
ROTATION = (
    "health_gathering",
    "ammo_gathering",
    "armor_gathering",
    "shooting_practice",
    "navigation_practice",
    "deathmatch_practice",
)


@pytest.fixture(scope="module")
def thesis():
    return load_config(THESIS)


# --------------------------------------------------------------------------- thesis.toml


def test_thesis_game_and_agent(thesis):
    assert thesis.game.actions == BUTTONS
    assert thesis.game.actions[0] == "ATTACK" and thesis.game.actions[5] == "MOVE_FORWARD"
    assert thesis.game.frameskip == 3
    assert thesis.game.resolution == "RES_160X120"
    assert thesis.game.episode_start_time == 10
    assert thesis.game.fov == 90.0
    assert 0.9 <= thesis.agent.gamma < 1.0
    assert thesis.agent.init_weight == 1.0
    assert thesis.seeds == 20
    assert thesis.checkpoint_every > 0
    assert thesis.source == str(THESIS)


def test_thesis_methods_match_spec_table(thesis):
    assert tuple(thesis.methods) == METHOD_NAMES
    pre = thesis.methods["pretrain"]
    assert pre.maps == () and pre.bias is True and pre.steps == 300_000
    assert pre.alpha == Schedule(0.5, 0.001, 300_000)
    assert pre.epsilon == Schedule(0.5, 0.01, 200_000)
    for name in ("train", "rotate"):
        m = thesis.methods[name]
        assert m.steps == 3_000_000 and m.bias is False
        assert m.alpha == Schedule(0.5, 0.001, 3_000_000)
        assert m.epsilon == Schedule(0.3, 0.01, 2_500_000)
    for name in ("finetune", "finetune_rotate"):
        m = thesis.methods[name]
        assert m.steps == 1_500_000 and m.bias is False
        assert m.alpha == Schedule(0.01, 0.0, 1_500_000)
        assert m.epsilon == Schedule(0.1, 0.01, 1_000_000)
    assert thesis.methods["train"].maps == ("deathmatch_practice",)
    assert thesis.methods["finetune"].maps == ("deathmatch_practice",)
    assert thesis.methods["train"].episodes_per_map == 0
    for name in ("rotate", "finetune_rotate"):
        assert thesis.methods[name].maps == ROTATION
        assert thesis.methods[name].episodes_per_map == 10
    # thesis 6.3: pretrained agents see as many steps as the others, 5 * 3e5 + 1.5e6 = 3e6
    total = len(MODULE_NAMES) * pre.steps + thesis.methods["finetune"].steps
    assert total == thesis.methods["train"].steps


def test_thesis_evaluation(thesis):
    e = thesis.evaluation
    assert (e.map, e.every, e.episodes, e.epsilon) == ("validation", 500_000, 50, 0.0)
    assert e.pretrained_only_episodes == 1200
    # docs/maps.md: the validation map is never trained on
    for method in thesis.methods.values():
        assert e.map not in method.maps
    assert e.map not in thesis.pretrain_maps.values()


def test_thesis_rewards_are_table_1(thesis):
    r = {name: m.reward for name, m in thesis.modules.items()}
    for name, event in (("ammo", "ammo"), ("health", "health"), ("armor", "armor")):
        assert (r[name].events, r[name].living) == ({f"pickups_{event}": 10}, 0.001)
    assert (r["shooting"].events, r["shooting"].living) == ({"kills": 100, "shots": -10}, 0.001)
    ex = r["exploration"]
    assert (ex.circle_radius, ex.circle_scale, ex.living) == (210, 100, 0.001)
    assert ex.bump_threshold > 16  # beyond the player's radius, or it never fires
    assert 0 < ex.bump_penalty < 0.25  # smaller than a full step's movement reward


def test_the_thesis_era_reward_keys_read_as_event_weights(thesis):
    data = config_to_dict(thesis)
    data["modules"]["ammo"]["reward"] = {"pickup": 10.0, "living": 0.001}
    data["modules"]["shooting"]["reward"] = {"kill": 100.0, "shot": 10.0, "living": 0.001}
    old = config_from_dict(data, "old run.toml")
    assert old.modules["ammo"].reward == thesis.modules["ammo"].reward
    assert old.modules["shooting"].reward == thesis.modules["shooting"].reward
    data["modules"]["ammo"]["reward"] = {"pickup": 10.0, "pickups_ammo": 5.0}
    with pytest.raises(QdError, match="modules.ammo.reward.pickups_ammo: given twice"):
        config_from_dict(data, "mixed.toml")


def test_thesis_modules_see_and_ignore(thesis):
    mods = thesis.modules
    assert tuple(mods) == MODULE_NAMES
    assert mods["ammo"].grid.kinds == ("shell", "shellbox")
    assert mods["health"].grid.kinds == ("medikit",)
    assert mods["armor"].grid.kinds == ("green_armor", "blue_armor")
    assert mods["shooting"].grid.kinds == ("imp",)
    assert isinstance(mods["exploration"].grid, DistanceGrid)
    assert mods["ammo"].ignore == (
        IgnoreRule("shells", ">=", 30, ("shellbox",)),
        IgnoreRule("shells", ">=", 47, ()),
    )
    assert mods["health"].ignore == (IgnoreRule("health", ">=", 100, ()),)
    assert mods["armor"].ignore == (
        IgnoreRule("armor", ">=", 100, ("green_armor",)),
        IgnoreRule("armor", ">=", 200, ()),
    )
    assert mods["shooting"].ignore == (IgnoreRule("shells", "<=", 0, ()),)
    assert mods["exploration"].ignore == ()


def test_thesis_grids_follow_the_engine(thesis):
    mods = thesis.modules
    for name in ("ammo", "health", "armor", "shooting"):
        assert isinstance(mods[name].grid, ObjectGrid)
    # shooting aims, so its angle sectors are finer than the gathering modules'
    assert mods["shooting"].grid.n_angle > mods["ammo"].grid.n_angle
    # 160x120 depth saturates at ~450 map units (docs/engine.md): bins beyond are meaningless
    ray_grid = mods["exploration"].grid
    assert ray_grid.max_dist <= 450 and 0 <= ray_grid.row <= 1
    assert ray_grid.rays * ray_grid.bins > 0


def test_thesis_maps(thesis):
    assert tuple(thesis.maps) == MAP_NAMES
    for name, m in thesis.maps.items():
        # thesis.toml says ../maps/<name>.wad: relative to the file, made absolute on load
        assert m.wad == str(REPO / "maps" / f"{name}.wad") and m.lump == "MAP01"
        assert "timeout" in m.ends_on and m.purpose
    for name in ("health_gathering", "ammo_gathering", "armor_gathering"):
        assert thesis.maps[name].score.items == 10
        assert thesis.maps[name].timeout <= 2 * 60 * 35  # a couple of minutes at most
    assert thesis.maps["health_gathering"].ends_on == ("all_items", "death", "timeout")
    shoot = thesis.maps["shooting_practice"]
    assert (shoot.score.kills, shoot.score.shots) == (100, -10)
    assert set(shoot.ends_on) == {"all_enemies", "no_ammo", "timeout"}
    assert thesis.maps["navigation_practice"].ends_on == ("timeout",)
    assert thesis.maps["navigation_practice"].score.exploration == 1
    for name in ("deathmatch_practice", "validation"):
        assert thesis.maps[name].score.kills == 100 and thesis.maps[name].score.items == 0
        assert thesis.maps[name].ends_on == ("death", "timeout")
        assert thesis.maps[name].timeout >= 3 * 60 * 35  # a safety net of several minutes
    assert thesis.pretrain_maps == {
        "ammo": "ammo_gathering",
        "health": "health_gathering",
        "armor": "armor_gathering",
        "shooting": "shooting_practice",
        "exploration": "navigation_practice",
    }


def test_quick_is_thesis_at_a_tiny_scale(thesis):
    quick = load_config(QUICK)
    assert quick.seeds == 2
    assert quick.methods["pretrain"].steps == 20_000
    assert quick.methods["train"].steps == quick.methods["rotate"].steps == 20_000
    assert quick.methods["finetune"].steps == 20_000
    assert quick.evaluation.every == 5000 and quick.evaluation.episodes == 5
    # alpha has no `steps` in thesis.toml: it anneals over the (smaller) method steps
    assert quick.methods["train"].alpha == Schedule(0.5, 0.001, 20_000)
    assert quick.methods["train"].epsilon == Schedule(0.3, 0.01, 16_667)
    # merged from the base: the agent, the modules and the maps cannot drift
    assert quick.game == thesis.game and quick.agent == thesis.agent
    assert quick.modules == thesis.modules and quick.maps == thesis.maps
    assert quick.methods["rotate"].maps == ROTATION


def test_known_names_match_vizdoom():
    vizdoom = pytest.importorskip("vizdoom")
    buttons = [b for b in vizdoom.Button.__members__ if not b.endswith("_DELTA")]
    assert sorted(BINARY_BUTTONS) == sorted(buttons)
    assert sorted(RESOLUTIONS) == sorted(vizdoom.ScreenResolution.__members__)


# --------------------------------------------------------------------------- bad input


class _Deleted:
    def __repr__(self) -> str:  # a stable test id (pytest-xdist compares them)
        return "<deleted>"


_DELETE = _Deleted()


def _set(data: dict, dotted: str, value: object) -> None:
    """Set (or delete) `a.b[0].c` in parsed TOML data."""
    parts = re.findall(r"[^.\[\]]+|\[\d+\]", dotted)
    node = data
    for part in parts[:-1]:
        node = node[int(part[1:-1])] if part.startswith("[") else node.setdefault(part, {})
    last = parts[-1]
    key = int(last[1:-1]) if last.startswith("[") else last
    if value is _DELETE:
        del node[key]
    else:
        node[key] = value


def _variant(tmp_path: Path, dotted: str, value: object) -> Path:
    data = tomllib.loads(THESIS.read_text())
    _set(data, dotted, value)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data))
    return path


_PRIO = {"variable": "health", "at": [[0, 3.0], [50, 1.0], [100, 1.0]]}

BAD_VALUES = [
    # (dotted key changed, new value, key named in the error, part of the problem)
    ("methods.train.steps", -5, "methods.train.steps", "must be >= 0, got -5"),
    ("seeds", 0, "seeds", "must be >= 1, got 0"),
    ("seeds", True, "seeds", "must be an integer, got true"),
    ("seeds", 2.5, "seeds", "must be an integer, got 2.5"),
    ("checkpoint_every", "often", "checkpoint_every", "must be an integer, got 'often'"),
    ("agent.gamma", 1.5, "agent.gamma", "must be <= 1, got 1.5"),
    ("agent.gamma", -0.1, "agent.gamma", "must be >= 0, got -0.1"),
    ("agent.gamma", "high", "agent.gamma", "must be a number, got 'high'"),
    ("agent.init_weight", True, "agent.init_weight", "must be a number, got true"),
    ("agent.init_weight", float("inf"), "agent.init_weight", "finite"),
    # agent.priorities (agent/arbitrators.py): module name -> {variable, at}
    ("agent.priorities", 3, "agent.priorities", "must be a table, got 3"),
    (
        "agent.priorities.helth",
        _PRIO,
        "agent.priorities.helth",
        "unknown module 'helth' (known: ammo, health, armor, shooting, exploration); "
        "did you mean 'health'?",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "variable": "hp"},
        "agent.priorities.health.variable",
        "unknown game variable 'hp' (known: health, armor, shells",
    ),
    ("agent.priorities.health", {"variable": "health"}, "agent.priorities.health.at", "missing"),
    (
        "agent.priorities.health",
        {**_PRIO, "at": []},
        "agent.priorities.health.at",
        "non-empty array of [value, factor] pairs",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "at": [[0, 3.0], [50, 1.0], [50, 2.0]]},
        "agent.priorities.health.at[2]",
        "breakpoint values must increase: 50 after 50",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "at": [[50, 1.0], [10, 2.0]]},
        "agent.priorities.health.at[1]",
        "must increase: 10 after 50",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "at": [[0, -1.0]]},
        "agent.priorities.health.at[0].factor",
        "must be >= 0, got -1",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "at": [[0, 1.0, 2.0]]},
        "agent.priorities.health.at[0]",
        "must be a [value, factor] pair",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "at": [["low", 1.0]]},
        "agent.priorities.health.at[0].value",
        "must be a number, got 'low'",
    ),
    (
        "agent.priorities.health",
        {**_PRIO, "weight": 2},
        "agent.priorities.health.weight",
        "unknown key",
    ),
    ("agent.priorities.Health", _PRIO, "agent.priorities.Health", "not a name"),
    ("game.actions", ["ATTACK", "FLY"], "game.actions[1]", "unknown action 'FLY'"),
    ("game.actions", ["ATTACK", "ATTACK"], "game.actions[1]", "listed twice"),
    ("game.actions", [], "game.actions", "must not be empty"),
    ("game.actions", "ATTACK", "game.actions", "must be an array"),
    ("game.resolution", "RES_1X1", "game.resolution", "unknown resolution 'RES_1X1'"),
    ("game.frameskip", 0, "game.frameskip", "must be >= 1"),
    ("game.fov", 0, "game.fov", "must be > 0"),
    ("game.fov", 180, "game.fov", "must be < 180"),
    ("modules.ammo.grid.n_dist", 0, "modules.ammo.grid.n_dist", "must be >= 1, got 0"),
    ("modules.shooting.grid.n_angle", 0, "modules.shooting.grid.n_angle", "must be >= 1"),
    ("modules.health.grid.max_r", -1.0, "modules.health.grid.max_r", "must be > 0"),
    ("modules.exploration.grid.bins", 0, "modules.exploration.grid.bins", "must be >= 1"),
    ("modules.exploration.grid.row", 1.5, "modules.exploration.grid.row", "must be <= 1"),
    ("modules.exploration.grid.rays", 0, "modules.exploration.grid.rays", "must be >= 1"),
    ("modules.ammo.grid.type", "hex", "modules.ammo.grid.type", "unknown grid type 'hex'"),
    ("modules.ammo.grid.kinds", ["shell", "rocket"], "modules.ammo.grid.kinds[1]", "'rocket'"),
    ("modules.ammo.ignore[0].op", ">", "modules.ammo.ignore[0].op", "unknown op '>'"),
    ("modules.ammo.ignore[1].variable", "mana", "modules.ammo.ignore[1].variable", "'mana'"),
    ("modules.armor.ignore[0].kinds", ["medikit"], "modules.armor.ignore[0].kinds[0]", "medikit"),
    (
        "modules.shooting.ignore[0].threshold",
        "none",
        "modules.shooting.ignore[0].threshold",
        "number",
    ),
    ("modules.shooting.reward.shot", -10.0, "modules.shooting.reward.shot", "must be >= 0"),
    ("modules.ammo.reward.living", -0.001, "modules.ammo.reward.living", "must be >= 0"),
    ("modules.ammo.reward.bonus", 1.0, "modules.ammo.reward.bonus", "unknown key"),
    (
        "modules.exploration.reward.circle_scale",
        0.0,
        "modules.exploration.reward.circle_scale",
        "> 0",
    ),
    (
        "modules.exploration.ignore",
        [{"variable": "health", "op": ">=", "threshold": 1, "kinds": []}],
        "modules.exploration.ignore",
        "distance-grid",
    ),
    # Modules are an open set: a new one is checked like the others...
    ("modules.magic", {"grid": {}}, "modules.magic.grid.type", "missing"),
    ("modules.Magic", {"grid": {}}, "modules.Magic", "not a name"),
    # ...and one taken away leaves its pretrain map naming nothing.
    ("modules.armor", _DELETE, "pretrain_maps.armor", "unknown key"),
    ("maps.validation.ends_on", ["death", "bored"], "maps.validation.ends_on[1]", "'bored'"),
    ("maps.validation.ends_on", [], "maps.validation.ends_on", "must not be empty"),
    ("maps.validation.timeout", 0, "maps.validation.timeout", "must be >= 1"),
    ("maps.validation.lump", "TOOLONGNAME", "maps.validation.lump", "lump name"),
    ("maps.validation.score.deaths", 1.0, "maps.validation.score.deaths", "unknown key"),
    ("maps.validation.wad", 3, "maps.validation.wad", "must be a string, got 3"),
    ("pretrain_maps.ammo", "moon", "pretrain_maps.ammo", "unknown map 'moon'"),
    ("pretrain_maps.armor", _DELETE, "pretrain_maps.armor", "missing"),
    ("pretrain_maps.pistol", "validation", "pretrain_maps.pistol", "unknown key"),
    ("methods.rotate.maps", [*ROTATION, "mars"], "methods.rotate.maps[6]", "unknown map 'mars'"),
    ("methods.rotate.episodes_per_map", 0, "methods.rotate.episodes_per_map", "must be >= 1"),
    ("methods.train.maps", [], "methods.train.maps", "at least one map"),
    ("methods.train.stepz", 5, "methods.train.stepz", "unknown key (did you mean 'steps'?)"),
    ("methods.train.steps", _DELETE, "methods.train.steps", "missing"),
    ("methods.train.bias", 1, "methods.train.bias", "must be true or false, got 1"),
    ("methods.train.epsilon.start", 1.2, "methods.train.epsilon.start", "must be <= 1"),
    ("methods.train.epsilon.end", -0.1, "methods.train.epsilon.end", "must be >= 0"),
    ("methods.train.alpha.end", 0.9, "methods.train.alpha.end", "must be <= start (0.5)"),
    ("methods.finetune.epsilon.end", 0.2, "methods.finetune.epsilon.end", "must be <= start"),
    ("methods.pretrain.epsilon.steps", 400_000, "methods.pretrain.epsilon.steps", "300000"),
    ("methods.pretrain.alpha.steps", -1, "methods.pretrain.alpha.steps", "must be >= 0"),
    ("methods.walk", {}, "methods.walk", "unknown key"),
    ("evaluation.map", "moon", "evaluation.map", "unknown map 'moon'"),
    ("evaluation.every", -1, "evaluation.every", "must be >= 0"),
    ("evaluation.episodes", -1, "evaluation.episodes", "must be >= 0"),
    ("evaluation.epsilon", 2.0, "evaluation.epsilon", "must be <= 1, got 2"),
    ("evaluation", 5, "evaluation", "must be a table, got 5"),
    ("game", _DELETE, "game", "missing"),
    ("seedz", 3, "seedz", "unknown key (did you mean 'seeds'?)"),
]


@pytest.mark.parametrize(
    ("dotted", "value", "key", "problem"), BAD_VALUES, ids=[f"{b[0]}={b[1]!r}" for b in BAD_VALUES]
)
def test_bad_value_names_file_key_and_problem(tmp_path, dotted, value, key, problem):
    path = _variant(tmp_path, dotted, value)
    with pytest.raises(QdError) as err:
        load_config(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}: "), message
    assert problem in message, message


def test_the_example_error_line_exactly(tmp_path):
    path = _variant(tmp_path, "methods.train.steps", -5)
    with pytest.raises(QdError, match=r"^.*: methods\.train\.steps: must be >= 0, got -5$"):
        load_config(path)


def test_integral_float_is_accepted_for_an_integer():
    data = tomllib.loads(THESIS.read_text())
    data["methods"]["train"]["steps"] = 3e6  # TOML reads `3e6` as a float
    cfg = config_from_dict(data, origin="x.toml")
    assert cfg.methods["train"].steps == 3_000_000 and isinstance(cfg.methods["train"].steps, int)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("seeds = = 3\n", "invalid TOML"),
        ('[game]\nactions = ["ATTACK"\n', "invalid TOML"),
        ("seeds = 3\nseeds = 4\n", "invalid TOML"),
        ("base = 3\n", "base: must be a config file name, got 3"),
        ('base = "nowhere.toml"\n', "base: no such config file"),
    ],
)
def test_bad_file_is_one_line(tmp_path, text, problem):
    path = tmp_path / "broken.toml"
    path.write_text(text)
    with pytest.raises(QdError) as err:
        load_config(path)
    assert str(err.value).startswith(f"{path}: ")
    assert problem in str(err.value) and "\n" not in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(
        QdError,
        match=r"nope\.toml: no such config file \(shipped, by name: ablations, arbitrators, "
        r"beyond, epsilon_study, medium, projectile, quick, thesis\)$",
    ):
        load_config(tmp_path / "nope.toml")


def test_not_utf8(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00seeds")
    with pytest.raises(QdError, match="not UTF-8"):
        load_config(path)


# --------------------------------------------------------------------------- base files


def test_base_is_relative_to_the_file_and_deep_merged(tmp_path, thesis):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mine.toml").write_text(
        f'base = "{THESIS.as_posix()}"\n'  # an absolute base works too
        "seeds = 3\n"
        "[modules.ammo.grid]\nn_angle = 5\n"
    )
    (tmp_path / "child.toml").write_text(
        'base = "sub/mine.toml"\n'
        "[methods.train]\nsteps = 1000\nepsilon = {start = 0.3, end = 0.01, steps = 10}\n"
    )
    cfg = load_config(tmp_path / "child.toml")
    assert cfg.seeds == 3
    assert cfg.modules["ammo"].grid.n_angle == 5
    assert cfg.modules["ammo"].grid.kinds == ("shell", "shellbox")  # merged, not replaced
    assert cfg.methods["train"].steps == 1000
    assert cfg.methods["train"].alpha.steps == 1000  # no steps: the method's
    assert cfg.methods["rotate"] == thesis.methods["rotate"]


def test_base_cycle_is_an_error(tmp_path):
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(QdError, match="leads back to itself"):
        load_config(tmp_path / "a.toml")


def test_error_in_merged_config_names_the_loaded_file(tmp_path):
    path = tmp_path / "child.toml"
    path.write_text(f'base = "{THESIS.as_posix()}"\n[evaluation]\nepisodes = -3\n')
    with pytest.raises(QdError, match=r"child\.toml: evaluation\.episodes: must be >= 0, got -3$"):
        load_config(path)


# --------------------------------------------------------------------------- overrides


def test_override_sets_values_and_rescales_schedules(thesis):
    cfg = override(thesis, {"methods.train.steps": 1000, "evaluation.every": 500, "seeds": 2})
    assert cfg.seeds == 2 and cfg.evaluation.every == 500
    train = cfg.methods["train"]
    assert train.steps == 1000
    assert train.alpha == Schedule(0.5, 0.001, 1000)  # whole run -> whole run
    assert train.epsilon == Schedule(0.3, 0.01, 833)  # 2.5e6/3e6 of 1000 = 833.3
    assert cfg.methods["rotate"] == thesis.methods["rotate"]
    assert cfg.source == thesis.source
    assert thesis.methods["train"].steps == 3_000_000  # the original is untouched


def test_override_keeps_explicit_schedule_steps(thesis):
    cfg = override(thesis, {"methods.pretrain.steps": 600, "methods.pretrain.epsilon.steps": 600})
    assert cfg.methods["pretrain"].epsilon.steps == 600
    assert cfg.methods["pretrain"].alpha.steps == 600


def test_override_accepts_lists(thesis):
    cfg = override(thesis, {"methods.train.maps": ("shooting_practice",)})
    assert cfg.methods["train"].maps == ("shooting_practice",)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"methods.train.steps": -5}, "overrides: methods.train.steps: must be >= 0, got -5"),
        ({"methods.train.steps": "many"}, "overrides: methods.train.steps: must be an integer"),
        ({"evaluation.every": -1}, "overrides: evaluation.every: must be >= 0, got -1"),
        (
            {"methods.trian.steps": 5},
            "overrides: methods.trian: unknown key (did you mean 'train'?)",
        ),
        ({"seeds.value": 5}, "overrides: seeds: is a value, not a table"),
        ({"methods..steps": 5}, "overrides: 'methods..steps': not a dotted key"),
        ({"evaluation.map": "moon"}, "overrides: evaluation.map: unknown map 'moon'"),
    ],
)
def test_override_validates(thesis, changes, message):
    with pytest.raises(QdError) as err:
        override(thesis, changes)
    assert str(err.value).startswith(message), str(err.value)


# --------------------------------------------------------------------------- writing


@pytest.mark.parametrize("path", [THESIS, QUICK])
def test_dump_load_round_trip(tmp_path, path):
    cfg = load_config(path)
    out = tmp_path / "run.toml"
    out.write_text(dump_config(cfg, meta={"git_commit": "abc123", "versions": {"qdcli": "0.1"}}))
    again = load_config(out)
    assert again == cfg
    assert again.source == str(out)  # where it came from is not part of equality
    assert config_to_dict(again) == config_to_dict(cfg)
    assert tomllib.loads(out.read_text())["meta"]["git_commit"] == "abc123"


def test_priorities_are_read_written_and_absent_by_default(tmp_path, thesis):
    assert thesis.agent.priorities == ()
    assert "priorities" not in config_to_dict(thesis)["agent"]  # run.toml as before
    cfg = override(thesis, {"agent.priorities.health": _PRIO})
    assert cfg.agent.priorities == (
        Priority("health", "health", ((0.0, 3.0), (50.0, 1.0), (100.0, 1.0))),
    )
    out = tmp_path / "run.toml"
    out.write_text(dump_config(cfg, meta={}))
    assert load_config(out) == cfg
    one = override(thesis, {"agent.priorities.ammo": {"variable": "shells", "at": [[5, 2]]}})
    assert one.agent.priorities[0].at == ((5.0, 2.0),)  # one breakpoint: a constant factor


def test_config_to_dict_is_plain_data(thesis):
    data = config_to_dict(thesis)
    assert "source" not in data and "base" not in data
    assert data["methods"]["rotate"]["maps"] == list(ROTATION)
    assert data["modules"]["exploration"]["grid"]["type"] == "distance"
    assert config_from_dict(data, origin="x") == thesis
    tomli_w.dumps(data)  # raises on anything TOML cannot hold


def test_equality_ignores_only_the_source(thesis):
    assert replace(thesis, source="elsewhere.toml") == thesis
    assert replace(thesis, seeds=19) != thesis


# --------------------------------------------------------------------------- fingerprint


def test_fingerprint_follows_the_weight_layout(thesis):
    def fp(cfg, module):
        return module_fingerprint(cfg.game.actions, cfg.modules[module])

    ammo = fp(thesis, "ammo")
    assert re.fullmatch(r"[0-9a-f]{16}", ammo)
    assert fp(load_config(QUICK), "ammo") == ammo
    assert fp(thesis, "health") != ammo  # the module's name is part of it
    finer = override(thesis, {"modules.ammo.grid.n_angle": 11})
    assert fp(finer, "ammo") != ammo
    assert fp(finer, "health") == fp(thesis, "health")
    # not part of the layout: rewards, ignore rules, schedules, bias
    other = override(
        thesis,
        {
            "modules.ammo.reward.pickups_ammo": 1.0,
            "modules.ammo.ignore": [],
            "methods.train.bias": True,
            "agent.gamma": 0.5,
        },
    )
    assert fp(other, "ammo") == ammo
    fewer_actions = override(thesis, {"game.actions": ["ATTACK", "TURN_LEFT"]})
    assert fp(fewer_actions, "ammo") != ammo


# --------------------------------------------------------------------------- CLI

runner = CliRunner()


def test_cli_show_prints_the_thesis_numbers(monkeypatch):
    monkeypatch.chdir(REPO)  # the default --config is relative: experiments/thesis.toml
    result = runner.invoke(app, ["config", "show"])
    assert result.exit_code == 0, result.output
    out = " ".join(result.output.split())
    for expected in (
        "experiments/thesis.toml",
        "3,000,000",
        "0.5 → 0.001 over 300,000",
        "0.3 → 0.01 over 2,500,000",
        "0.01 → 0 over 1,500,000",
        "500,000",
        "1,200",
        "shells >= 47: all",
        "+100/kill",
        "validation",
        "finetune_rotate",
        "RES_160X120",
    ):
        assert expected in out, expected


def test_cli_show_names_every_key_by_its_set_key_and_fits_80_columns():
    from rich.console import Console

    from qdcli.cli.config import TABLES, render, settings
    from qdcli.config import config_to_dict

    cfg = load_config(THESIS)
    console = Console(width=80, record=True)
    render(cfg, console)
    lines = console.export_text().splitlines()
    assert max(map(len, lines)) <= 80
    keys = {line.split()[0] for line in lines if line.strip()}

    def leaves(node, prefix=""):
        for key, value in node.items():
            if isinstance(value, dict):
                yield from leaves(value, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}"

    data = {k: v for k, v in config_to_dict(cfg).items() if k not in TABLES}
    expected = set(leaves(data))
    assert {"agent.normalize_alpha", "agent.arbitrator", "agent.init_weight"} <= expected
    assert expected <= keys and expected == set(settings(cfg))
    for name in (*cfg.modules, *cfg.maps, *cfg.methods):
        assert name in keys, name
    text = " ".join(lines)
    for number in ("3,000,000", "2,500,000", "1,500,000", "10,500 tics", "(72 features)"):
        assert number in text, number  # never cut at the line's end
    assert "site-packages" not in text and "wad validation.wad:MAP01" in text


def test_cli_show_previews_a_set():
    result = runner.invoke(
        app, ["config", "show", "-c", str(QUICK), "--set", "agent.gamma=0.9", "--set",
              "methods.train.steps=1234"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert re.search(r"agent\.gamma\s+0\.9\b", result.output)
    assert "steps 1,234;" in result.output
    bad = runner.invoke(app, ["config", "show", "-c", str(QUICK), "--set", "agent.gama=1"])
    assert bad.exit_code == 2 and "agent.gama" in bad.output


def test_cli_show_one_method(monkeypatch):
    result = runner.invoke(app, ["config", "show", "--config", str(QUICK), "--method", "pretrain"])
    assert result.exit_code == 0, result.output
    out = " ".join(result.output.split())  # as read, whatever the lines' width
    assert "20,000" in out and "each module's pretrain map" in out
    assert "navigation_practice" in out and "validation" in out
    assert "deathmatch_practice" not in out  # pretraining never plays it
    assert "finetune" not in out


def test_cli_show_toml_loads_back(tmp_path):
    result = runner.invoke(app, ["config", "show", "-c", str(QUICK), "--toml"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "shown.toml"
    out.write_text(result.output)
    assert load_config(out) == load_config(QUICK)


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["--config", "{bad}"], "methods.train.steps: must be >= 0, got -5"),
        (["--config", "{missing}"], "no such config file"),
        (["--config", str(THESIS), "--method", "walk"], "unknown method 'walk'"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, args, problem):
    bad = _variant(tmp_path, "methods.train.steps", -5)
    args = [a.format(bad=bad, missing=tmp_path / "missing.toml") for a in args]
    result = runner.invoke(app, ["config", "show", *args])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1, result.output
    assert lines[0].startswith("qd: error: ") and problem in lines[0]
    assert "Traceback" not in result.output


# ------------------------------------------------------------------ --score rules


def test_score_rule_from_text_and_its_errors():
    from qdcli.config import ScoreRule, parse_score_rule

    assert parse_score_rule("kills=100, items=10,shots=-10,survival=0.5") == ScoreRule(
        items=10.0, kills=100.0, shots=-10.0, survival=0.5
    )
    assert parse_score_rule("survival=1") == ScoreRule(survival=1.0)
    for text, words in (
        ("frags=3", "'frags=3' is not TERM=WEIGHT"),
        ("kills", "'kills' is not TERM=WEIGHT"),
        ("kills=lots", "kills: 'lots' is not a number"),
        ("kills=inf", "kills: must be finite"),
        ("kills=1,kills=2", "kills given twice"),
    ):
        with pytest.raises(QdError, match=re.escape(words)):
            parse_score_rule(text)


def test_the_survival_term_counts_seconds_and_adds_nothing_when_unset():
    from dataclasses import replace

    from qdcli.config import ScoreRule
    from qdcli.run.loop.episode import EpisodeTally

    cfg = load_config(THESIS)
    m = cfg.maps["validation"]
    tally = EpisodeTally({**EpisodeTally().counts, "kills": 3, "shots": 5})
    assert tally.score(m, 700) == 300.0  # 100 per kill, nothing for time
    timed = replace(m, score=ScoreRule(kills=100.0, shots=-10.0, survival=2.0))
    assert tally.score(timed, 700) == 300.0 - 50.0 + 2.0 * 20.0  # 700 tics = 20 s
