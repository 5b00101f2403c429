"""`qd init DIR`, `qd maps ... --src DIR/maps` and `--config NAME`: a user's own copy of
the configs and maps, and the shipped ones by name."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.config import load_config
from qdcli.data import config_names, maps_dir

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def qd(*args) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def test_version_and_short_help():
    assert qd("--version") == (0, "qd 0.1.0\n")
    code, out = qd("-h")
    assert code == 0 and "pretrain" in out and "init" in out
    code, out = qd("maps", "build", "-h")
    assert code == 0 and "--src" in out


def test_config_by_name_is_the_shipped_file():
    assert config_names() == (
        "ablations",
        "arbitrators",
        "beyond",
        "epsilon_study",
        "medium",
        "projectile",
        "quick",
        "thesis",
    )
    assert load_config("quick") == load_config(REPO / "experiments" / "quick.toml")
    assert load_config("quick").source == str(REPO / "experiments" / "quick.toml")
    code, out = qd("config", "show", "--config", "quik")
    assert code == 2
    assert out.strip() == (
        "qd: error: 'quik': no such config file or shipped config "
        "(shipped: ablations, arbitrators, beyond, epsilon_study, medium, projectile, quick, "
        "thesis; or give a path to a .toml file)"
    )


def test_init_copies_configs_and_maps_whose_configs_play_the_copies(tmp_path):
    code, out = qd("init", tmp_path / "mine")
    assert code == 0, out
    mine = tmp_path / "mine"
    assert sorted(p.name for p in (mine / "experiments").iterdir()) == [
        "ablations.toml",
        "arbitrators.toml",
        "beyond.toml",
        "epsilon_study.toml",
        "medium.toml",
        "projectile.toml",
        "quick.toml",
        "thesis.toml",
    ]
    shipped = sorted(p.name for p in maps_dir().iterdir() if p.suffix in (".toml", ".wad"))
    assert sorted(p.name for p in (mine / "maps").iterdir()) == shipped
    assert (mine / "maps" / "validation.wad").read_bytes() == (
        maps_dir() / "validation.wad"
    ).read_bytes()
    assert f"wrote {len(config_names())} configs" in out and "qd maps build --src" in out
    cfg = load_config(mine / "experiments" / "quick.toml")  # base = thesis.toml, copied too
    assert {m.wad for m in cfg.maps.values()} == {
        str((mine / "maps" / f"{name}.wad").resolve()) for name in cfg.maps
    }
    # Every hyperparameter but the WAD paths equals the shipped config's.
    shipped_cfg = load_config("quick")
    assert cfg.methods == shipped_cfg.methods and cfg.modules == shipped_cfg.modules


def test_init_never_overwrites(tmp_path):
    assert qd("init", tmp_path)[0] == 0
    edited = tmp_path / "experiments" / "quick.toml"
    edited.write_text("# mine\n")
    code, out = qd("init", tmp_path)
    assert code == 2 and len(out.strip().splitlines()) == 1
    first = tmp_path / "experiments" / "ablations.toml"
    more = len(config_names()) + 2 * len(list((REPO / "maps").glob("*.toml"))) - 1  # sources, WADs
    assert out == (
        f"qd: error: {first} already exists (and {more} more); qd init never overwrites a file\n"
    )
    assert edited.read_text() == "# mine\n"


def test_a_config_naming_a_shipped_base(tmp_path):
    own = tmp_path / "own.toml"
    own.write_text('base = "quick"\nseeds = 3\n')
    cfg = load_config(own)
    assert cfg.seeds == 3 and cfg.maps == load_config("quick").maps
    own.write_text('base = "quik"\n')
    with pytest.raises(
        Exception,
        match=r"base: no shipped config .quik. \(shipped: ablations, arbitrators, beyond, epsilon",
    ):
        load_config(own)


def test_maps_list_and_show_read_the_src_folder(tmp_path):
    assert qd("init", tmp_path)[0] == 0
    src = tmp_path / "maps" / "shooting_practice.toml"
    src.write_text(src.read_text().replace("shells = 20", "shells = 35"))
    code, out = qd("maps", "list", "--src", tmp_path / "maps")
    assert code == 0, out
    assert "35 shells" in out
    code, out = qd("maps", "list")
    assert "35 shells" not in out and "20 shells" in out
    code, out = qd(
        "maps", "show", "shooting_practice", "--src", tmp_path / "maps", "--out", tmp_path / "s.png"
    )
    assert code == 0 and (tmp_path / "s.png").stat().st_size > 1000


@pytest.mark.engine
def test_maps_build_src_writes_beside_the_sources(tmp_path):
    assert qd("init", tmp_path)[0] == 0
    maps = tmp_path / "maps"
    src = maps / "shooting_practice.toml"
    src.write_text(src.read_text().replace("shells = 20", "shells = 35"))
    before = (maps / "validation.wad").read_bytes()
    code, out = qd("maps", "build", "--src", maps)
    assert code == 0, out
    assert f"built {maps / 'shooting_practice.wad'}" in out
    assert (maps / "validation.wad").read_bytes() == before  # unchanged source, same bytes
    changed = (maps / "shooting_practice.wad").read_bytes()
    assert changed != (maps_dir() / "shooting_practice.wad").read_bytes()
