"""Tests of qdcli.summary and `qd summary` on synthetic runs with hand-checkable numbers."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
import typer
from rich.console import Console
from thesis_names import MODULE_NAMES
from typer.testing import CliRunner

from qdcli.analysis import summary
from qdcli.cli.app import _QdGroup
from qdcli.cli.plot import register
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, log_path, write_log

T_975_2 = 4.302652729911275  # scipy.stats.t.ppf(0.975, 2)


def make_run(root: Path, name: str, method: str, finals, *, steps=2000, phases=None) -> Path:
    """Seeds 0..n-1; seed k's evaluations score 0 then finals[k] (2 episodes each).

    Episodes: 100 steps each up to `steps`; obey_shooting is 0.2 in the last 10% of
    training and 0.9 before; other obey rates 0.5. phases: pretrain module names.
    """
    run_dir = root / name
    run_dir.mkdir(parents=True)
    meta = {"run": {"name": name, "method": method, "seeds": list(range(len(finals)))}}
    (run_dir / "run.toml").write_text(tomli_w.dumps(meta))
    for seed, final in enumerate(finals):
        eps, evs = [], []
        for phase in phases or [method]:
            for i, start in enumerate(range(0, steps, 100)):
                end = start + 100
                obey = {f"obey_{m}": 0.5 for m in MODULE_NAMES}
                obey["obey_shooting"] = 0.2 if end > 0.9 * steps else 0.9
                eps.append(dict(run=name, method=method, seed=seed, phase=phase, episode=i,
                                map="deathmatch_practice", step_start=start, step_end=end,
                                steps=100, score=1.0, **obey))  # fmt: skip
            for idx, score in enumerate([0.0, final] if method != "evaluate" else [final]):
                for e in range(2):
                    evs.append(dict(run=name, method=method, seed=seed, phase=phase,
                                    eval_index=idx, train_step=idx * steps, eval_episode=e,
                                    map="validation", score=float(score)))  # fmt: skip
        if method != "evaluate":
            write_log(log_path(run_dir, seed, EPISODES), eps, EPISODES)
        write_log(log_path(run_dir, seed, EVALS), evs, EVALS)
    return run_dir


def test_final_scores_and_obey_rates_by_hand(tmp_path):
    run = make_run(tmp_path, "a", "train", [100, 200, 300])
    rows, pairs = summary.summarize([run], ci="t", n_boot=200)
    assert len(pairs) == 0
    (r,) = rows.to_dict("records")
    assert (r["run"], r["method"], r["seeds"], r["steps"], r["episodes"]) == (
        "a",
        "train",
        3,
        2000,
        60,
    )
    assert r["final_mean"] == pytest.approx(200.0)
    half = T_975_2 * 100.0 / math.sqrt(3)
    assert (r["final_lo"], r["final_hi"]) == pytest.approx((200 - half, 200 + half))
    assert r["iqm"] == pytest.approx(200.0)  # 3 seeds: floor(3/4) = 0 cut from each end
    assert r["iqm_lo"] >= 100 and r["iqm_hi"] <= 300
    assert (r["max"], r["best_seed"]) == (300.0, 2)
    assert r["obey_shooting"] == pytest.approx(0.2)  # only the last 10% of training
    assert r["obey_ammo"] == pytest.approx(0.5)


def test_pairs_evaluate_and_pretrain_rows(tmp_path):
    a = make_run(tmp_path, "a", "rotate", [100, 200, 300])
    b = make_run(tmp_path, "b", "train", [10, 20, 30])
    ev = make_run(tmp_path, "pre-only", "evaluate", [50, 70])
    pre = make_run(tmp_path, "pre", "pretrain", [1, 2], steps=1000, phases=["ammo", "shooting"])
    rows, pairs = summary.summarize([a, b, ev, pre], n_boot=200, seed=1)
    assert list(rows["run"]) == ["a", "b", "pre-only", "pre", "pre"]
    assert list(rows["phase"]) == ["rotate", "train", "evaluate", "ammo", "shooting"]
    e = rows[rows["run"] == "pre-only"].iloc[0]
    assert e["final_mean"] == pytest.approx(60.0) and e["steps"] == 0 and e["episodes"] == 0
    assert np.isnan(e["obey_shooting"])
    assert list(rows.loc[rows["run"] == "pre", "steps"]) == [1000, 1000]  # per module
    poi = pairs.set_index(["x", "y"])
    assert poi.loc[("a", "b"), "poi"] == 1.0  # every seed of a beats every seed of b
    assert poi.loc[("b", "pre-only"), "poi"] == 0.0
    assert poi.loc[("pre [ammo]", "pre [shooting]"), "poi"] == 0.5  # same scores: ties
    assert len(pairs) == 10  # all 5 rows are evaluated on "validation" here
    assert ((pairs["lo"] <= pairs["poi"]) & (pairs["poi"] <= pairs["hi"])).all()
    console = Console(record=True, width=250)
    for table in summary.render_tables(rows, pairs):
        console.print(table)
    text = console.export_text()
    assert "pre [ammo]" in text and "pre [shooting]" in text  # not eaten as rich markup
    # Reproducible, and a row's numbers do not depend on the other runs given.
    again, _ = summary.summarize([a], n_boot=200, seed=1)
    assert again.iloc[0]["final_lo"] == rows.iloc[0]["final_lo"]


def test_renderers(tmp_path):
    a = make_run(tmp_path, "a", "train", [100, 200, 300])
    b = make_run(tmp_path, "b", "train", [10, 20, 30])
    rows, pairs = summary.summarize([a, b], ci="t", n_boot=100)
    csv = summary.render_csv(rows, pairs)
    main, pair_csv = csv.split("\n\n")
    parsed = pd.read_csv(io.StringIO(main))
    assert list(parsed["final_mean"]) == pytest.approx([200.0, 20.0])
    assert pd.read_csv(io.StringIO(pair_csv))["poi"].tolist() == [1.0]
    md = summary.render_markdown(rows, pairs)
    lines = md.splitlines()
    assert lines[0].startswith("| run | method | seeds |") and lines[1].startswith("| --- |")
    # 3 seeds above 3 seeds: Newcombe's interval keeps room below 1 (a bootstrap: [1, 1]).
    assert "200.0 [" in md and "| a | b | 1.00 [0.50, 1.00] |" in md
    assert "P(X > Y) [95% CI, Newcombe score interval]" in md
    tables = summary.render_tables(rows, pairs)
    # Scores, the runs, behaviour (obey rates), pairs: each narrow enough for a terminal.
    assert [t.row_count for t in tables] == [2, 2, 2, 1]
    assert [c.header for c in tables[2].columns][-1] == "obey"


def test_the_terminal_tables_fit_80_columns_and_cut_no_number(tmp_path):
    runs = [
        make_run(tmp_path, name, "train", scores)
        for name, scores in (
            ("a-run-with-a-long-name", [1234.5, -1000.25, 2500.75]),
            ("b", [10, 20, 30]),
            ("c", [-5.5, 3.25, 99.5]),
        )
    ]
    rows, pairs = summary.summarize(runs, ci="t", n_boot=100)
    console = Console(record=True, width=80)
    for table in summary.render_tables(rows, pairs):
        console.print(table)
    text = console.export_text()
    assert max(len(line) for line in text.splitlines()) <= 80
    header, cells = summary.display_rows(rows, compact=True)
    words = set(text.split())
    numbers = [header.index(h) for h in ("final mean [95% CI]", "IQM [95% CI]", "max", "seeds")]
    for row in cells:
        for i in numbers:
            for word in row[i].split():
                assert word in words, (header[i], row[i])  # whole, on one line


def test_summary_errors(tmp_path):
    with pytest.raises(QdError, match="no run directories"):
        summary.summarize([])
    with pytest.raises(QdError, match="--ci"):
        summary.summarize([make_run(tmp_path, "a", "train", [1, 2])], ci="z")


@pytest.fixture
def cli():
    app = typer.Typer(cls=_QdGroup)
    register(app)
    return lambda *args: CliRunner().invoke(app, [str(a) for a in args])


def test_cli_summary_formats(tmp_path, cli):
    a = make_run(tmp_path, "a", "train", [100, 200, 300])
    b = make_run(tmp_path, "b", "train", [10, 20, 30])
    res = cli("summary", a, b, "--format", "csv")
    assert res.exit_code == 0, res.output
    assert pd.read_csv(io.StringIO(res.output.split("\n\n")[0]))["seeds"].tolist() == [3, 3]
    res = cli("summary", a, "--format", "markdown")
    assert res.exit_code == 0 and res.output.startswith("| run |")
    res = cli("summary", a, b)
    assert res.exit_code == 0 and "probability of improvement" in res.output
    assert "200 [" in res.output  # compact: no decimals from 100 up


def test_cli_summary_errors_are_one_line(tmp_path, cli):
    def one_line(res):
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("qd: error: "), res.output
        return lines[0]

    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no evals logs" in one_line(cli("summary", empty))
    bad = make_run(tmp_path, "bad", "train", [1, 2])
    log_path(bad, 0, EVALS).write_bytes(b"\x00garbage, not parquet")
    assert "corrupt Parquet" in one_line(cli("summary", bad))
    assert "--format" in one_line(cli("summary", bad, "--format", "xml"))


def test_against_gives_each_row_its_probability_of_beating_one_run(tmp_path, cli):
    base = make_run(tmp_path, "thesis", "finetune_rotate", [100, 200, 300])
    better = make_run(tmp_path, "memory", "finetune_rotate", [400, 500, 600])
    worse = make_run(tmp_path, "arbi_q", "finetune_rotate", [0, 10, 20])
    rows, pairs = summary.summarize([base, better, worse], n_boot=200)
    table = summary.against(rows, pairs, "thesis")
    assert table["label"].tolist() == ["thesis", "memory", "arbi_q"]
    assert math.isnan(table["poi"][0])
    assert table["poi"][1:].tolist() == [1.0, 0.0]  # both ways round the pairs' order
    lo, hi = table.loc[2, ["poi_lo", "poi_hi"]]
    assert 0.0 <= lo <= 0.0 <= hi < 0.6
    res = cli("summary", base, better, worse, "--against", "thesis")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0] == "| run | method | seeds | final mean [95% CI] | P(> thesis) [95% CI] |"
    assert lines[3].startswith("| memory | finetune_rotate | 3 | 500 [") and "| 1.00 [" in lines[3]
    res = cli("summary", base, better, "--against", "thesys")
    assert res.exit_code == 2 and "--against: no row 'thesys' (rows: thesis, memory)" in res.output


def test_against_draws_each_row_with_its_interval_and_the_baseline_line(tmp_path, cli):
    runs = [make_run(tmp_path, n, "finetune_rotate", f) for n, f in
            (("thesis", [100, 200, 300]), ("memory", [400, 500, 600]))]  # fmt: skip
    rows, pairs = summary.summarize(runs, n_boot=200)
    drawn = summary.against_figure(summary.against(rows, pairs, "thesis"), "thesis", "validation")
    ax = drawn.figure.axes[0]
    ticks = dict(zip([t.get_text() for t in ax.get_yticklabels()], ax.get_yticks(), strict=True))
    assert ticks == {"thesis": 1, "memory": 0}  # the table's order, top down
    assert ax.lines[-1].get_xdata()[0] == pytest.approx(200.0)  # the baseline's mean
    assert drawn.data["final_mean"].tolist() == pytest.approx([200.0, 500.0])
    res = cli("summary", *runs, "--against", "thesis", "--plot", tmp_path / "fig")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fig" / "against-thesis.png").stat().st_size > 5_000
    assert (tmp_path / "fig" / "against-thesis.csv").is_file()
    res = cli("summary", *runs, "--plot", tmp_path / "fig")
    assert res.exit_code == 2 and "--plot: draws the --against table" in res.output
