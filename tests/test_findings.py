"""Tests of qdcli.analysis.findings and `qd findings`: per-seed tables whose statistics can
be checked by hand, synthetic run folders for the reading side, and the README's table
against the committed example data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from thesis_names import MODULE_NAMES
from typer.testing import CliRunner

from qdcli.analysis import findings as fd
from qdcli.cli.app import app
from qdcli.config import config_to_dict, load_config
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, log_path, write_log

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "results" / "example" / "findings"
T_975_2 = 4.302652729911275  # scipy.stats.t.ppf(0.975, 2)
T_975_3 = 3.182446305284263  # scipy.stats.t.ppf(0.975, 3)


# ------------------------------------------------------------------ per-seed tables


def tables(evals: dict[str, tuple[str, list[list[float]]]], *, source=None, obey=(), maps=()):
    """FindingsData from {run: (method, per-seed evaluation scores)}; every evaluation has
    10 episodes; runs in `source` start from the pretrain run "pre"."""
    runs, ev = [], []
    for name, (method, per_seed) in evals.items():
        runs.append({"run": name, "method": method, "seeds": len(per_seed), "commit": "abc1234",
                     "config": f"cfg-{name}", "source": "pre" if name in (source or ()) else "",
                     "modules": "", "eps_start": math.nan, "eps_end": math.nan,
                     "eval_map": "validation"})  # fmt: skip
        for seed, scores in enumerate(per_seed):
            for i, score in enumerate(scores):
                ev.append({"run": name, "seed": seed, "eval_index": i, "train_step": 1000 * i,
                           "episodes": 10, "score": float(score)})  # fmt: skip
    return fd.FindingsData(
        pd.DataFrame(runs, columns=list(fd._EMPTY["runs"])),
        pd.DataFrame(ev, columns=list(fd._EMPTY["seed_evals"])),
        pd.DataFrame(list(obey), columns=list(fd._EMPTY["seed_obey"])),
        pd.DataFrame(list(maps), columns=list(fd._EMPTY["seed_maps"])),
    )


def by_key(found):
    return {f.key: f for f in found}


def part(finding, label):
    return next(p for p in finding.parts if p.label == label)


# ------------------------------------------------------------------------ the rule


@pytest.mark.parametrize(
    ("lo", "hi", "side", "expected"),
    [
        (1.0, 3.0, ">", "reproduced"),
        (-3.0, -1.0, ">", "contradicted"),
        (-1.0, 3.0, ">", "inconclusive"),
        (0.0, 3.0, ">", "inconclusive"),  # touching the threshold is not "entirely"
        (-3.0, -1.0, "<", "reproduced"),
        (1.0, 3.0, "<", "contradicted"),
        (math.nan, math.nan, ">", "inconclusive"),
    ],
)
def test_verdict_rule(lo, hi, side, expected):
    assert fd.verdict(lo, hi, side) == expected


def test_verdict_rule_for_a_band_and_a_threshold():
    band = (0.05, 0.15)
    assert fd.verdict(0.06, 0.14, "in", band=band) == "reproduced"
    assert fd.verdict(0.01, 0.04, "in", band=band) == "contradicted"
    assert fd.verdict(0.16, 0.20, "in", band=band) == "contradicted"
    assert fd.verdict(0.04, 0.10, "in", band=band) == "inconclusive"
    assert fd.verdict(0.91, 0.95, ">", threshold=0.9) == "reproduced"
    with pytest.raises(QdError, match="side"):
        fd.verdict(0.0, 1.0, "=")


def test_combine():
    assert fd.combine(["reproduced", "reproduced"]) == "reproduced"
    assert fd.combine(["reproduced", "inconclusive"]) == "inconclusive"
    assert fd.combine(["reproduced", "contradicted", "inconclusive"]) == "contradicted"
    assert fd.combine(["reproduced", "not tested"]) == "inconclusive"  # not all tested
    assert fd.combine(["contradicted", "not tested"]) == "contradicted"
    assert fd.combine(["not tested"]) == fd.combine([]) == "not tested"


# --------------------------------------------------------------------- statistics

# Three seeds each. train: 0 -> 600, 700, 800 (final - start = 600, 700, 800: mean 700, sd
# 100). finetune from the same pretrained seeds as finetune_rotate, both starting at 1000.
GRID = {
    "train": ("train", [[0, 300, 600], [0, 350, 700], [0, 400, 800]]),
    "rotate": ("rotate", [[0, 500, 900], [0, 500, 1000], [0, 500, 1100]]),
    "finetune": ("finetune", [[1000, 700, 700], [1000, 800, 800], [1000, 900, 900]]),
    "finetune_rotate": ("finetune_rotate", [[1000, 1100, 1200], [1000, 1100, 1300],
                                            [1000, 1100, 1400]]),
    "pretrained_only": ("evaluate", [[1500], [1600], [1700]]),
}  # fmt: skip


def test_within_run_change_is_a_paired_t_interval():
    f1 = by_key(fd.compute(tables(GRID, source=("finetune", "finetune_rotate")))[0])["F1"]
    p = part(f1, "train: final − start")
    half = T_975_2 * 100 / math.sqrt(3)
    assert (p.estimate, p.lo, p.hi) == pytest.approx((700, 700 - half, 700 + half))
    assert (p.kind, p.n, p.episodes, p.verdict) == ("paired t", "3", 60, "reproduced")
    assert f1.verdict == "reproduced"


def test_drop_is_the_mean_after_the_start_not_the_minimum():
    # finetune: after the start 700/700, 800/800, 900/900 -> drops -300, -200, -100.
    f4 = by_key(fd.compute(tables(GRID, source=("finetune", "finetune_rotate")))[0])["F4"]
    drop = part(f4, "finetune: after − start")
    half = T_975_2 * 100 / math.sqrt(3)
    assert (drop.estimate, drop.lo, drop.hi) == pytest.approx((-200, -200 - half, -200 + half))
    # [-448, +48]: three seeds 100 apart cannot tell a drop of 200 from none.
    assert drop.verdict == "inconclusive" and drop.side == "<"
    # Evaluations that only scatter around the start: each seed's minimum is below it,
    # the mean after the start is not, so no drop is found.
    noise = {"finetune": ("finetune", [[1000, 950, 1050], [1000, 1060, 940], [1000, 990, 1010]])}
    p = part(by_key(fd.compute(tables(noise))[0])["F4"], "finetune: after − start")
    assert p.estimate == pytest.approx(0.0) and p.verdict == "inconclusive"
    # The thesis's effect for the power line: from finetune's start to train's final level.
    assert drop.effect == pytest.approx(1000 - 700) and drop.effect_source.startswith("thesis")


def test_runs_from_the_same_pretrained_seeds_are_paired_others_are_welch():
    found = by_key(fd.compute(tables(GRID, source=("finetune", "finetune_rotate")))[0])
    # finetune_rotate's drop +150, +200, +250 minus finetune's -300, -200, -100: +450,
    # +400, +350, paired by seed: mean 400, sd 50.
    p = part(found["F5"], "ft_rotate − ft: drop")
    half = T_975_2 * 50 / math.sqrt(3)
    assert p.kind == "paired t"
    assert (p.estimate, p.lo, p.hi) == pytest.approx((400, 400 - half, 400 + half))
    # rotate vs train: independent runs, Welch on finals 900/1000/1100 vs 600/700/800.
    q = part(found["F3"], "rotate − train: final")
    assert q.kind == "Welch t" and q.n == "3 vs 3" and q.estimate == pytest.approx(300)
    se = math.sqrt(100**2 / 3 + 100**2 / 3)  # df = 4 with equal spreads and sizes
    assert (q.lo, q.hi) == pytest.approx(
        (300 - 2.7764451051977987 * se, 300 + 2.7764451051977987 * se)
    )
    # Every rotate seed above every train seed: P = 1, and Newcombe's 3 vs 3 interval keeps
    # room below it (stats tests check its numbers).
    assert q.poi == pytest.approx((1.0, 0.5010187607, 1.0))
    assert q.poi_text == "P = 1.00 [0.50, 1.00]"
    # Without a shared pretrain run the two finetunes are compared by Welch.
    unpaired = part(by_key(fd.compute(tables(GRID))[0])["F5"], "ft_rotate − ft: drop")
    assert unpaired.kind == "Welch t" and unpaired.estimate == pytest.approx(400)


def test_missing_runs_are_named_and_leave_a_finding_untested():
    found = by_key(fd.compute(tables({"train": GRID["train"]}))[0])
    assert found["F1"].verdict == "inconclusive"  # train's part tested, the rest missing
    assert part(found["F1"], "rotate: final − start").note == "runs missing: rotate"
    assert found["F6"].verdict == "not tested"
    assert "runs missing: pretrained_only" in part(found["F6"], "pretrained − train: final").note
    assert found["F7"].verdict == "not tested" and found["F9"].verdict == "not tested"
    text = fd.render_text(found.values())
    assert "runs missing" in text


def test_epsilon_slope_is_paired_by_seed():
    data = tables({})
    rows, ev = [], []
    # Seed k's final score at ε = 0.05, 0.10, 0.20: 1000 - 1000 ε (1.5 + 0.5 k) + 50 k, so
    # its least-squares slope is -1000 (1.5 + 0.5 k) per unit ε: -150, -200, -250 per 0.1.
    for eps in (0.05, 0.10, 0.20):
        name = f"shooting_eps{eps:.2f}"
        rows.append({"run": name, "method": "finetune_modules", "seeds": 3, "commit": "c",
                     "config": "x", "source": "pre", "modules": "shooting", "eps_start": eps,
                     "eps_end": eps, "eval_map": "validation"})  # fmt: skip
        for k in range(3):
            for i, score in enumerate([1000.0, 1000 - 1000 * eps * (1.5 + 0.5 * k) + 50 * k]):
                ev.append({"run": name, "seed": k, "eval_index": i, "train_step": i,
                           "episodes": 5, "score": score})  # fmt: skip
    data.runs, data.seed_evals = pd.DataFrame(rows), pd.DataFrame(ev)
    f7 = by_key(fd.compute(data)[0])["F7"]
    slope = part(f7, "slope per +0.1 ε")
    half = T_975_2 * 50 / math.sqrt(3)
    assert (slope.estimate, slope.lo, slope.hi) == pytest.approx((-200, -200 - half, -200 + half))
    assert slope.verdict == "reproduced" and f7.verdict == "reproduced"
    ends = part(f7, "lowest ε − highest ε")
    assert ends.estimate == pytest.approx(300) and not ends.counts  # 0.15 * 1000 * 2


def test_f8_disobedience_band_and_epsilon_share():
    obey = [{"run": "finetune", "seed": k, "episodes": 100, "steps": 10_000, "disobey": d,
             "eps_disobey": 0.04} for k, d in enumerate([0.09, 0.10, 0.11, 0.10])]  # fmt: skip
    found = by_key(fd.compute(tables(GRID, obey=obey))[0])
    total = part(found["F8"], "finetune: disobeyed")
    half = T_975_3 * math.sqrt(2 / 3 * 1e-4) / 2  # sd of (9, 10, 11, 10)% = 0.8165 points
    assert (total.estimate, total.lo, total.hi) == pytest.approx((0.10, 0.10 - half, 0.10 + half))
    assert total.verdict == "reproduced" and found["F8"].verdict == "reproduced"
    assert total.note == "ε alone: 4.0% (40% of it)"
    beyond = part(found["F8"], "finetune: beyond ε")
    assert beyond.estimate == pytest.approx(0.06) and not beyond.counts
    assert fd.estimate_text(total) == "10.0 [8.7, 11.3]%"
    # A rate far below the band contradicts "about 10%".
    low = [dict(r, disobey=r["disobey"] / 4) for r in obey]
    assert by_key(fd.compute(tables(GRID, obey=low))[0])["F8"].verdict == "contradicted"


def test_f9_share_of_the_maximum():
    maps = []
    for k, (health, shooting) in enumerate([(190, 700), (195, 690), (200, 710)]):
        maps += [{"run": "finetune_rotate", "seed": k, "map": "health_gathering", "episodes": 5,
                  "score": health},
                 {"run": "finetune_rotate", "seed": k, "map": "shooting_practice",
                  "episodes": 5, "score": shooting}]  # fmt: skip
    f9 = by_key(fd.compute(tables(GRID, maps=maps))[0])["F9"]
    health = part(f9, "health: score / 200")
    assert health.estimate == pytest.approx(0.975) and health.verdict == "reproduced"
    shooting = part(f9, "shooting: score / 720")
    assert shooting.estimate == pytest.approx(700 / 720)
    assert part(f9, "ammo: score / 200").verdict == "not tested"
    assert f9.verdict == "inconclusive"  # ammo and armor untested


def test_power_line_uses_the_per_seed_spread():
    f1 = by_key(fd.compute(tables(GRID))[0])["F1"]
    p = part(f1, "train: final − start")
    # effect measured 700, sd 100: d = 7; at 2 seeds t(0.975, 1) = 12.7 is too wide.
    assert p.effect_source == "measured" and p.seeds_needed == 3
    f3 = by_key(
        fd.compute(tables({**GRID, "rotate": ("rotate", [[0, 0, 500], [0, 0, 400], [0, 0, 600]])}))[
            0
        ]
    )["F3"]
    p = part(f3, "rotate − train: final")  # measured -200: on the other side, no number
    assert p.seeds_needed is None and p.effect_source == "measured: on the other side"
    assert "parts: none" in f3.power_text


# ------------------------------------------------------------------ rendering


def test_terminal_table_fits_80_columns_and_flags_few_seeds():
    found, notes = fd.compute(tables(GRID, source=("finetune", "finetune_rotate")))
    text = fd.render_text(found, notes)
    assert max(len(line) for line in text.splitlines()) <= 80
    assert "F1  reproduced" in text and "3*" in text


def test_markdown_and_csv_carry_provenance():
    data = tables(GRID, source=("finetune", "finetune_rotate"))
    found, notes = fd.compute(data)
    md = fd.render_markdown(found, data, notes)
    assert md.startswith("# The thesis's findings") and "**reproduced** when the 95% CI" in md
    assert "train:cfg-train" in md and "`abc1234`" in md
    csv = pd.read_csv(__import__("io").StringIO(fd.render_csv(found, data)))
    assert list(csv.columns) == list(fd.CSV_COLUMNS)
    row = csv[(csv["finding"] == "F1") & (csv["part"] == "train: final − start")].iloc[0]
    assert row["estimate"] == 700 and row["few_seeds"] and row["configs"] == "train:cfg-train"


def test_readme_block_replacement():
    text = "intro\n<!-- findings:begin -->\nold table\n<!-- findings:end -->\nrest\n"
    new = fd.replace_block(text, "NEW\n")
    assert new == "intro\n<!-- findings:begin -->\nNEW\n<!-- findings:end -->\nrest\n"
    assert fd.readme_table(new) == "NEW\n"
    with pytest.raises(QdError, match="findings:begin"):
        fd.replace_block("no markers", "x")


# --------------------------------------------------------------- reading run folders

CONFIG = config_to_dict(load_config(REPO / "experiments" / "thesis.toml"))


def write_run(root: Path, name: str, method: str, finals, *, source=None, episodes=None):
    """Seeds 0..n-1: evaluation 0 scores 100, evaluation 1 scores finals[k] (2 episodes
    each); `episodes(seed)` -> training episode rows."""
    run_dir = root / name
    run_dir.mkdir(parents=True)
    meta = {"name": name, "method": method, "seeds": list(range(len(finals))),
            "git_commit": "0123456789abcdef"}  # fmt: skip
    if source:
        meta["from"] = str(root / source)
    (run_dir / "run.toml").write_text(tomli_w.dumps({"run": meta, "config": CONFIG}))
    for seed, final in enumerate(finals):
        scores = [final] if method == "evaluate" else [100.0, final]
        evs = [dict(run=name, method=method, seed=seed, phase=method, eval_index=i,
                    train_step=1000 * i, eval_episode=e, map="validation", score=float(s),
                    kills=1, steps=10, end_reason="death", wall_s=0.1)
               for i, s in enumerate(scores) for e in range(2)]  # fmt: skip
        write_log(log_path(run_dir, seed, EVALS), evs, EVALS)
        if episodes is not None:
            write_log(log_path(run_dir, seed, EPISODES), episodes(name, method, seed), EPISODES)
    return run_dir


def episode_rows(name, method, seed):
    """10 episodes of 100 steps: obey_shooting 0.9 at ε 0.06 (the first 5) and 0.95 at
    ε 0.0; maps alternate health_gathering / deathmatch_practice, scores 180 / 500."""
    rows = []
    for i in range(10):
        m = "health_gathering" if i % 2 == 0 else "deathmatch_practice"
        rows.append(dict(run=name, method=method, seed=seed, phase=method, episode=i, map=m,
                         step_start=100 * i, step_end=100 * (i + 1), steps=100,
                         score=180.0 if i % 2 == 0 else 500.0, reward=0.0, kills=0, shots=0,
                         epsilon=0.06 if i < 5 else 0.0, alpha=0.01,
                         **{f"obey_{k}": math.nan for k in MODULE_NAMES},
                         end_reason="death", wall_s=0.1))  # fmt: skip
        rows[-1]["obey_shooting"] = 0.9 if i < 5 else 0.95
    return rows


@pytest.fixture
def grid(tmp_path):
    root = tmp_path / "grid"
    write_run(root, "train", "train", [600, 700, 800])
    write_run(root, "finetune", "finetune", [900, 950, 1000], source="pre",
              episodes=episode_rows)  # fmt: skip
    write_run(root, "finetune_rotate", "finetune_rotate", [1000, 1100, 1200], source="pre",
              episodes=episode_rows)  # fmt: skip
    write_run(root, "pretrained_only", "evaluate", [1300, 1400, 1500])
    (root / "figures").mkdir()  # not a run: no run.toml
    return root


def test_collect_reads_per_seed_tables(grid):
    data = fd.collect(fd.find_run_dirs(grid))
    assert list(data.runs["run"]) == ["finetune", "finetune_rotate", "pretrained_only", "train"]
    assert set(data.runs["commit"]) == {"0123456"} and data.runs["config"].nunique() == 1
    assert set(data.runs.loc[data.runs["method"] == "finetune", "source"]) == {"pre"}
    ev = data.seed_evals.set_index(["run", "seed", "eval_index"])
    assert ev.loc[("train", 2, 1), "score"] == 800 and ev.loc[("train", 2, 1), "episodes"] == 2
    ob = data.seed_obey[data.seed_obey["run"] == "finetune"].iloc[0]
    assert ob["disobey"] == pytest.approx(0.075)  # (5 x 0.1 + 5 x 0.05) / 10, equal lengths
    assert ob["eps_disobey"] == pytest.approx(0.06 * 5 / 6 / 2)
    maps = data.seed_maps.set_index(["seed", "map"])
    # The last 20% of 1000 steps: episodes ending at 900 (deathmatch) and 1000 (health)...
    # i.e. ending after 800: the 9th (health, i = 8) and the 10th (deathmatch).
    assert maps.loc[(0, "health_gathering"), "episodes"] == 1
    assert maps.loc[(0, "health_gathering"), "score"] == 180


def test_stored_tables_give_the_same_report(grid, tmp_path):
    data = fd.collect(fd.find_run_dirs(grid))
    found, notes = fd.compute(data)
    fd.write_report(found, data, notes, tmp_path / "out", with_data=True)
    again, stored = fd.load(tmp_path / "out")
    assert stored
    found2, _ = fd.compute(again)
    assert fd.readme_block(found2, again) == fd.readme_block(found, data)
    assert fd.render_csv(found2, again) == fd.render_csv(found, data)


def test_declares_findings():
    assert fd.declares_findings(fd.compute(tables(GRID))[0])
    assert not fd.declares_findings(fd.compute(tables({}))[0])


# --------------------------------------------------------------------------- CLI


@pytest.fixture
def cli():
    return lambda *args: CliRunner().invoke(app, [str(a) for a in args])


def test_cli_findings_prints_and_writes(grid, cli):
    res = cli("findings", grid)
    assert res.exit_code == 0, res.output
    assert "F1  " in res.output and "F9  " in res.output
    table = res.output.split("\n", 1)[1].split("wrote ")[0]
    assert max(len(line) for line in table.splitlines()) <= 80
    out = grid / "findings"
    for name in ("findings.md", "findings.csv", "data/runs.csv", "data/seed_evals.csv"):
        assert (out / name).is_file(), name
    # The data folder is itself an input: the same table again.
    again = cli("findings", out)
    assert again.exit_code == 0 and again.output.split("\n", 1)[1].split("wrote ")[0] == table


def test_cli_findings_readme_mode(grid, cli, tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- findings:begin -->\nhand-typed\n<!-- findings:end -->\n")
    res = cli("findings", grid, "--out", tmp_path / "f", "--readme", readme)
    assert res.exit_code == 0, res.output
    data, _ = fd.load(tmp_path / "f")
    assert fd.readme_table(readme.read_text()) == fd.readme_block(fd.compute(data)[0], data)


def _one_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qd: error: "), res.output
    return lines[0]


def test_cli_findings_bad_input_is_one_line(grid, cli, tmp_path):
    assert "no such results folder" in _one_line(cli("findings", tmp_path / "nope"))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no runs" in _one_line(cli("findings", empty))
    assert "is one run" in _one_line(cli("findings", grid / "train"))
    bad = tmp_path / "bad"
    (bad / "data").mkdir(parents=True)
    for name in fd.DATA_FILES:
        (bad / "data" / f"{name}.csv").write_text("nothing,useful\n1,2\n")
    assert "missing columns" in _one_line(cli("findings", bad))
    readme = tmp_path / "R.md"
    readme.write_text("no markers\n")
    line = _one_line(cli("findings", grid, "--out", tmp_path / "o", "--readme", readme))
    assert "findings:begin" in line


# --------------------------------------------------------------------- the README


def test_readme_findings_table_is_qd_findings_on_the_example_data():
    data, stored = fd.load(EXAMPLE)
    assert stored
    found, _ = fd.compute(data)
    readme = (REPO / "README.md").read_text()
    assert fd.readme_table(readme) == fd.readme_block(found, data)
    # and the committed findings files are that output too
    assert (EXAMPLE / "findings.csv").read_text() == fd.render_csv(found, data)


def test_example_data_is_small():
    sizes = [p.stat().st_size for p in EXAMPLE.rglob("*") if p.is_file()]
    assert sum(sizes) < 200_000
    assert np.all(np.array(sizes) > 0)
