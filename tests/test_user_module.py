"""A sixth module written only in a user's TOML (docs/extending.md, recipe 1): after `qd
init DIR`, a module that sees imp fireballs and loses 1 per point of health pretrains on
a map, trains with the thesis's five, logs its own reward and obey columns, and shows in
`qd plot` and `qd summary`. Nothing under qdcli/ is edited."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import qdcli
from qdcli.cli.app import app
from qdcli.config import load_config

FIREBALL_MODULE = """\
base = "quick.toml"

# A sixth module: the imps' fireballs in view, rewarded -1 per point of health lost.
[modules.fireball.grid]
type = "object"
kinds = ["imp_fireball"]
max_r = 800.0
n_dist = 4
n_angle = 6

[modules.fireball.reward]
health_lost = -1.0

[pretrain_maps]
fireball = "deathmatch_practice"
"""

runner = CliRunner()
BUDGET = ["--seeds", "1", "--steps", "600", "--eval-every", "0", "--eval-episodes", "1"]


def qd(*args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


def _package_digest() -> str:
    root = Path(qdcli.__file__).parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()


def test_the_module_is_a_config_section(tmp_path):
    qd("init", tmp_path / "mine")
    config = tmp_path / "mine" / "experiments" / "fireball.toml"
    config.write_text(FIREBALL_MODULE)
    cfg = load_config(config)
    assert cfg.module_names == ("ammo", "health", "armor", "shooting", "exploration", "fireball")
    assert cfg.modules["fireball"].reward.events == {"health_lost": -1.0}
    assert cfg.pretrain_maps["fireball"] == "deathmatch_practice"


@pytest.mark.engine
def test_a_sixth_module_from_toml_pretrains_trains_logs_and_plots(tmp_path):
    before = _package_digest()
    qd("init", tmp_path / "mine")
    config = tmp_path / "mine" / "experiments" / "fireball.toml"
    config.write_text(FIREBALL_MODULE)
    results = tmp_path / "results"
    common = ["--config", config, "--results", results, *BUDGET]

    qd("pretrain", "--module", "fireball", "--name", "pre", *common)
    pre = pd.read_parquet(results / "pre" / "seed=0" / "episodes.parquet")
    assert set(pre["phase"]) == {"fireball"}
    assert "reward_fireball" in pre and "obey_fireball" in pre
    # Its reward is exactly its rule: -1 per point of health lost, nothing else.
    np.testing.assert_allclose(pre["reward_fireball"], -pre["health_lost"])
    assert pre["health_lost"].sum() > 0  # the imps' fireballs hit on deathmatch_practice

    qd("train", "--name", "joint", *common)
    joint = pd.read_parquet(results / "joint" / "seed=0" / "episodes.parquet")
    for m in ("ammo", "shooting", "exploration", "fireball"):
        assert f"reward_{m}" in joint and f"obey_{m}" in joint
    np.testing.assert_allclose(
        joint[[f"reward_{m}" for m in load_config(config).module_names]].sum(axis=1),
        joint["reward"],
    )
    weights = np.load(results / "joint" / "seed=0" / "weights.npz")
    assert any("fireball" in k for k in weights.files)

    out = qd("summary", results / "joint", results / "pre")
    assert "fireball" in out
    qd("plot", results / "pre", "--out", tmp_path / "fig")
    assert any(p.suffix == ".png" for p in (tmp_path / "fig").rglob("*"))
    assert _package_digest() == before  # qdcli/ untouched


MY_RANGE = """\
base = "quick.toml"

# A map of my own (its source maps/my_range.toml, built with qd maps build --src): the
# shooting module pretrains there.
[maps.my_range]
wad = "../maps/my_range.wad"
lump = "MAP01"
timeout = 2100
ends_on = ["all_enemies", "no_ammo", "timeout"]
score = { kills = 100.0, shots = -10.0 }
purpose = "my shooting range"

[pretrain_maps]
shooting = "my_range"
"""


@pytest.mark.engine
def test_a_map_of_ones_own_is_a_source_and_a_config_table(tmp_path):
    """docs/extending.md, recipe 3: a new map is its source file and a [maps] table."""
    mine = tmp_path / "mine"
    qd("init", mine)
    source = (mine / "maps" / "shooting_practice.toml").read_text()
    (mine / "maps" / "my_range.toml").write_text(source)
    qd("maps", "build", "--src", mine / "maps")
    assert (mine / "maps" / "my_range.wad").is_file()
    config = mine / "experiments" / "my_range.toml"
    config.write_text(MY_RANGE)
    results = tmp_path / "results"
    qd("pretrain", "--module", "shooting", "--config", config, "--results", results,
       "--name", "range", *BUDGET)  # fmt: skip
    eps = pd.read_parquet(results / "range" / "seed=0" / "episodes.parquet")
    assert set(eps["map"]) == {"my_range"} and eps["kills"].sum() > 0
