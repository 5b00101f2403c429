"""Tests of qdcli.figures and `qd plot`: synthetic, schema-true runs with known numbers."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
import typer
from matplotlib import colors as mcolors
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection, QuadMesh
from thesis_names import MODULE_NAMES
from typer.testing import CliRunner

from qdcli.agent.features import feature_layout
from qdcli.agent.weights import ModuleWeights, save_weights
from qdcli.analysis import curve_figures, run_data, weight_figures
from qdcli.analysis.drawn import write_drawn
from qdcli.cli.app import _QdGroup
from qdcli.cli.plot import register
from qdcli.config import config_to_dict, load_config, override
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, log_path, write_log

REPO = Path(__file__).resolve().parent.parent
T_975_2 = 4.302652729911275  # scipy.stats.t.ppf(0.975, 2)
PRETRAIN_STEPS = 1000
ROTATION = ["health_gathering", "shooting_practice", "deathmatch_practice"]
# run.toml's [config]: a whole config (analysis reads it with the config loader).
CONFIG = config_to_dict(
    override(
        load_config(REPO / "experiments" / "thesis.toml"),
        {
            "methods.pretrain.steps": PRETRAIN_STEPS,
            "methods.train.steps": 2000,
            "methods.rotate.maps": ROTATION,
            "methods.rotate.steps": 3000,
            "methods.finetune.steps": 2000,
            "methods.finetune_rotate.maps": ROTATION,
            "methods.finetune_rotate.steps": 2000,
        },
    )
)


def episode_rows(run, method, seed, *, phase=None, maps=("deathmatch_practice",), steps=2000,
                 length=100, score=None):  # fmt: skip
    """One seed's episodes of `length` steps up to `steps`, cycling through `maps`.

    score(seed, map, step_end) -> the episode's score (default 100 * (seed + 1)).
    """
    score = score or (lambda s, m, e: 100.0 * (s + 1))
    rows = []
    for i, start in enumerate(range(0, steps, length)):
        m = maps[i % len(maps)]
        end = start + length
        rows.append(
            dict(run=run, method=method, seed=seed, phase=phase or method, episode=i, map=m,
                 step_start=start, step_end=end, steps=length, score=score(seed, m, end),
                 reward=1.0, kills=1, shots=2, epsilon=0.1, alpha=0.01,
                 **{f"obey_{k}": 0.5 for k in MODULE_NAMES}, end_reason="death", wall_s=0.1)
        )  # fmt: skip
    return rows


def eval_rows(run, method, seed, scores, *, phase=None, map_name="validation", every=1000,
              episodes=2):  # fmt: skip
    """Evaluations 0..len(scores)-1 at train_step i*every; every episode scores scores[i]."""
    return [
        dict(run=run, method=method, seed=seed, phase=phase or method, eval_index=i,
             train_step=i * every, eval_episode=e, map=map_name, score=float(s), kills=1,
             steps=10, end_reason="death", wall_s=0.1)
        for i, s in enumerate(scores) for e in range(episodes)
    ]  # fmt: skip


def write_run(root: Path, name: str, method: str, seeds: dict, *, meta=None, config=None) -> Path:
    """A run directory: run.toml plus seed=<k>/{episodes,evals}.parquet.

    seeds: seed -> (episode rows or None, eval rows or None).
    """
    run_dir = root / name
    run_dir.mkdir(parents=True)
    run = {"name": name, "method": method, "seeds": list(seeds), **(meta or {})}
    (run_dir / "run.toml").write_text(tomli_w.dumps({"run": run, "config": config or CONFIG}))
    for seed, (eps, evs) in seeds.items():
        if eps is not None:
            write_log(log_path(run_dir, seed, EPISODES), eps, EPISODES)
        if evs is not None:
            write_log(log_path(run_dir, seed, EVALS), evs, EVALS)
    return run_dir


def train_run(root, name="train", method="train", final=(100, 200, 300), **kw) -> Path:
    """3 seeds, constant training scores 100/200/300, eval scores ending at `final`."""
    seeds = {
        s: (
            episode_rows(name, method, s, maps=kw.get("maps", ("deathmatch_practice",))),
            eval_rows(name, method, s, [0.0, 50.0, f], map_name=kw.get("eval_map", "validation")),
        )
        for s, f in enumerate(final)
    }
    return write_run(root, name, method, seeds, meta=kw.get("meta"))


def pretrain_run(root, name="pre", modules=MODULE_NAMES) -> Path:
    seeds = {}
    for s in range(2):
        eps, evs = [], []
        for i, m in enumerate(modules):
            map_name = f"{m}_map"
            eps += episode_rows(
                name, "pretrain", s, phase=m, maps=(map_name,), steps=PRETRAIN_STEPS,
                score=lambda s_, _m, _e, i=i: 10.0 * i + s_,
            )  # fmt: skip
            evs += eval_rows(name, "pretrain", s, [1.0, 2.0], phase=m, map_name=map_name)
        seeds[s] = (eps, evs)
    return write_run(root, name, "pretrain", seeds, meta={"modules": list(modules)})


def evaluate_run(root, name="pretrained", means=(50.0, 70.0), map_name="validation") -> Path:
    seeds = {s: (None, eval_rows(name, "evaluate", s, [m], map_name=map_name, episodes=4))
             for s, m in enumerate(means)}  # fmt: skip
    return write_run(root, name, "evaluate", seeds, meta={"weights": "results/pre"})


def opts(**kw) -> curve_figures.Options:
    return curve_figures.Options(**{"points": 4, "ci": "t", "n_boot": 200, **kw})


def by_stem(drawn):
    return {d.stem: d for d in drawn}


# ----------------------------------------------------------------------- aggregation


def test_training_curve_numbers_and_artists(tmp_path):
    run = run_data.load_run(train_run(tmp_path))
    drawn = by_stem(curve_figures.training_figures(run, run_data.read_episodes(run), opts()))
    assert set(drawn) == {"train-training", "train-training-minmax"}
    data = drawn["train-training"].data
    np.testing.assert_allclose(data["step"], [500, 1000, 1500, 2000])
    np.testing.assert_allclose(data["mean"], 200.0)
    half = T_975_2 * 100.0 / np.sqrt(3)
    np.testing.assert_allclose(data["lo"], 200.0 - half)
    np.testing.assert_allclose(data["hi"], 200.0 + half)
    assert (data["min"] == 100).all() and (data["max"] == 300).all() and (data["seeds"] == 3).all()
    assert set(data["run"]) == {"train"} and set(data["map"]) == {"deathmatch_practice"}
    ax = drawn["train-training"].figure.axes[0]
    (line,) = ax.get_lines()
    np.testing.assert_allclose(line.get_ydata(), 200.0)
    assert len([c for c in ax.collections if isinstance(c, PolyCollection)]) == 1
    assert "deathmatch_practice" in ax.get_title() and ax.get_xlabel() == curve_figures.STEP_LABEL
    assert ax.get_legend().get_texts()[0].get_text() == "mean, 95% CI (3 seeds)"
    mm = drawn["train-training-minmax"].figure.axes[0]
    ys = [ln.get_ydata() for ln in mm.get_lines()]
    np.testing.assert_allclose(ys[1], 100.0)
    np.testing.assert_allclose(ys[2], 300.0)


def test_minmax_figure_draws_single_episodes_by_default_seed_means_as_an_option(tmp_path):
    # Seed s's episodes alternate 0 and 100 * (s + 1), 4 to a bin of 400 steps (5 points):
    # each bin's per-seed means are 50, 100,
    # 150 (seed min/max 50 and 150) while its lowest and highest episodes are 0 and 300.
    def alternate(s, _m, end):
        return (end // 100 % 2) * 100.0 * (s + 1)

    seeds = {s: (episode_rows("tr", "train", s, score=alternate),
                 eval_rows("tr", "train", s, [0.0, 1.0])) for s in range(3)}  # fmt: skip
    run = run_data.load_run(write_run(tmp_path, "tr", "train", seeds))
    episodes = run_data.read_episodes(run)

    def spread_lines(**kw):
        drawn = by_stem(curve_figures.training_figures(run, episodes, opts(points=5, **kw)))
        ax = drawn["tr-training-minmax"].figure.axes[0]
        lines = ax.get_lines()
        return lines[1].get_ydata(), lines[2].get_ydata(), lines[1].get_label(), ax.get_title()

    lo, hi, label, title = spread_lines()
    np.testing.assert_allclose(lo, 0.0)
    np.testing.assert_allclose(hi, 300.0)
    assert label == "lowest / highest episode across 3 seeds" and "lowest / highest" in title
    lo, hi, label, _ = spread_lines(spread="seed")
    np.testing.assert_allclose(lo, 50.0)
    np.testing.assert_allclose(hi, 150.0)
    assert label == "min / max of the 3 seeds' means"
    with pytest.raises(QdError, match="--spread"):
        opts(spread="run")


def test_bootstrap_curve_is_reproducible_and_brackets_the_mean(tmp_path):
    run = run_data.load_run(train_run(tmp_path))
    a = curve_figures.curve_frame(run_data.read_episodes(run), opts(ci="bootstrap", seed=3))
    b = curve_figures.curve_frame(run_data.read_episodes(run), opts(ci="bootstrap", seed=3))
    pd.testing.assert_frame_equal(a, b)
    assert (a["lo"] >= 100).all() and (a["hi"] <= 300).all() and (a["lo"] < 200).all()


def test_rotation_run_has_one_panel_per_map(tmp_path):
    def score(s, m, e):
        return float(ROTATION.index(m) * 100 + s)

    seeds = {
        s: (episode_rows("rot", "rotate", s, maps=ROTATION, steps=3000, score=score),
            eval_rows("rot", "rotate", s, [1.0, 2.0]))
        for s in range(2)
    }  # fmt: skip
    run = run_data.load_run(write_run(tmp_path, "rot", "rotate", seeds))
    drawn = by_stem(
        curve_figures.training_figures(run, run_data.read_episodes(run), opts(points=3))
    )
    assert set(drawn) == {"rot-rotation", "rot-training", "rot-training-minmax"}
    fig = drawn["rot-rotation"].figure
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in visible] == ROTATION  # the config's rotation order
    data = drawn["rot-rotation"].data
    for i, m in enumerate(ROTATION):
        np.testing.assert_allclose(data.loc[data["map"] == m, "mean"], i * 100 + 0.5)
        np.testing.assert_allclose(data.loc[data["map"] == m, "step"], [1000, 2000, 3000])
    # The full-task curve (Figure 10) is the training map of the "train" method.
    assert set(drawn["rot-training"].data["map"]) == {"deathmatch_practice"}


def test_pretrain_run_has_one_panel_per_module(tmp_path):
    run = run_data.load_run(pretrain_run(tmp_path))
    d = curve_figures.pretrain_figure(run, run_data.read_episodes(run), opts())
    visible = [ax for ax in d.figure.axes if ax.get_visible()]
    assert [ax.get_title() for ax in visible] == [f"{m} on {m}_map" for m in MODULE_NAMES]
    for i, m in enumerate(MODULE_NAMES):
        rows = d.data[d.data["phase"] == m]
        np.testing.assert_allclose(rows["mean"], 10.0 * i + 0.5)  # seeds 0, 1
        np.testing.assert_allclose(rows["step"], [250, 500, 750, 1000])  # its own counter


def test_validation_offset_and_pretrained_line(tmp_path):
    pre = pretrain_run(tmp_path / "results")
    train_run(tmp_path / "results", "train")
    train_run(tmp_path / "results", "ft", "finetune", final=(10, 20, 30), meta={"from": str(pre)})
    evaluate_run(tmp_path / "results")
    dirs = [tmp_path / "results" / n for n in ("pre", "train", "ft", "pretrained")]
    drawn, notes = curve_figures.figures_for_runs(dirs, opts())
    assert notes == []
    d = by_stem(drawn)
    assert {"pre-pretrain", "validation", "validation-max"} <= set(d)
    data = d["validation"].data
    ft = data[data["run"] == "ft"]
    np.testing.assert_allclose(ft["step"], np.array([0, 1000, 2000]) + 5 * PRETRAIN_STEPS)
    np.testing.assert_allclose(ft["offset"], 5 * PRETRAIN_STEPS)
    tr = data[data["run"] == "train"]
    np.testing.assert_allclose(tr["step"], [0, 1000, 2000])
    assert tr["mean"].iloc[-1] == pytest.approx(200.0)
    assert tr["max"].iloc[-1] == pytest.approx(300.0)
    ref = data[data["kind"] == "reference"].iloc[0]
    assert ref["mean"] == pytest.approx(60.0) and ref["max"] == pytest.approx(70.0)
    ax = d["validation"].figure.axes[0]
    ft_line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("ft"))
    np.testing.assert_allclose(ft_line.get_xdata(), [5000, 6000, 7000])
    ref_line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("pretrained only"))
    assert list(ref_line.get_ydata()) == [60.0, 60.0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lb.startswith("pretrained only") for lb in labels) and len(labels) == 3
    assert ax.get_xlabel() == (
        "learning steps (finetune curves shifted by their modules' pretraining steps: 5,000)"
    )
    # 2000 steps of train, then a gap of 3000 in 7000: under half the axis, one panel.
    assert len(d["validation"].figure.axes) == 1
    max_ax = d["validation-max"].figure.axes[0]
    tr_max = next(ln for ln in max_ax.get_lines() if ln.get_label().startswith("train"))
    assert tr_max.get_ydata()[-1] == pytest.approx(300.0)


def test_a_shift_that_empties_most_of_the_axis_breaks_it_into_two_panels(tmp_path):
    # train: steps 0-2000; the finetune run shifted by 5 x 3000 = 15000: 15000-17000. The
    # gap (13000 of 17000) is most of the axis, so two panels share the y axis.
    pretrain_run(tmp_path, "pre")
    cfg = config_to_dict(override(load_config(REPO / "experiments" / "thesis.toml"),
                                  {"methods.pretrain.steps": 3000}))  # fmt: skip
    pre = tmp_path / "pre" / "run.toml"
    pre.write_text(tomli_w.dumps({**tomllib.loads(pre.read_text()), "config": cfg}))
    train_run(tmp_path, "train")
    train_run(tmp_path, "ft", "finetune", final=(10, 20, 30), meta={"from": "pre"})
    drawn, _ = curve_figures.figures_for_runs([tmp_path / "train", tmp_path / "ft"], opts())
    for stem in ("validation", "validation-max"):
        fig = by_stem(drawn)[stem].figure
        left, right = fig.axes
        assert left.get_xlim()[1] < 3000 and right.get_xlim()[0] > 14000
        assert left.get_shared_y_axes().joined(left, right)
        assert "axis broken" in fig.get_supxlabel() and "15,000" in fig.get_supxlabel()
        assert right.get_legend() is None and left.get_legend() is not None
    assert by_stem(drawn)["validation-max"].figure.axes[0].get_ylabel() == (
        "best evaluation episode's score"
    )


def test_each_arbitrator_has_one_colour_and_finetuned_runs_are_dashed(tmp_path):
    pretrain_run(tmp_path, "pre")
    names = []
    for arb in ("q_decomposition", "top_q"):
        cfg = config_to_dict(override(load_config(REPO / "experiments" / "thesis.toml"),
                                      {"methods.pretrain.steps": PRETRAIN_STEPS,
                                       "agent.arbitrator": arb}))  # fmt: skip
        for method in ("train", "finetune"):
            name = f"{method}-{arb}"
            seeds = {s: (episode_rows(name, method, s), eval_rows(name, method, s, [0.0, 1.0]))
                     for s in range(2)}  # fmt: skip
            meta = {"from": "pre"} if method == "finetune" else None
            write_run(tmp_path, name, method, seeds, meta=meta, config=cfg)
            names.append(name)
    drawn, _ = curve_figures.figures_for_runs([tmp_path / n for n in names], opts())
    for stem in ("validation", "validation-max"):
        ax = by_stem(drawn)[stem].figure.axes[0]
        lines = {ln.get_label().split(" ")[0].rstrip(","): ln for ln in ax.get_lines()}
        colour = {n: mcolors.to_hex(lines[n].get_color()) for n in names}
        assert colour["train-q_decomposition"] == colour["finetune-q_decomposition"]
        assert colour["train-top_q"] == colour["finetune-top_q"]
        assert colour["train-q_decomposition"] != colour["train-top_q"]
        assert lines["train-top_q"].get_linestyle() == "-"
        assert lines["finetune-top_q"].get_linestyle() == "--"


def test_curves_on_the_same_scores_stay_apart_by_their_markers(tmp_path):
    # Two agents that never score (e.g. two PPO baselines at 0) beside one that learns: the
    # flat lines coincide, their markers differ; nothing was shifted, so the x label says
    # only what the axis is.
    for name, final in (("a", (0, 0, 0)), ("b", (0, 0, 0)), ("c", (100, 200, 300))):
        train_run(tmp_path, name, final=final)
    drawn, _ = curve_figures.figures_for_runs([tmp_path / n for n in "abc"], opts())
    ax = by_stem(drawn)["validation"].figure.axes[0]
    lines = {ln.get_label().split(" ")[0]: ln for ln in ax.get_lines()}
    assert list(lines["a"].get_ydata()) == list(lines["b"].get_ydata())
    assert [lines[n].get_marker() for n in "abc"] == list(curve_figures.CURVE_MARKERS[:3])
    assert ax.get_xlabel() == curve_figures.STEP_LABEL


def test_a_grid_s_comparison_keeps_its_reference_colour_and_legend_off_the_curves(tmp_path):
    # Eight curves (the arbitrators grid) and the pretrained-only line: the line's colour is
    # none of the curves' (tab:purple is the fifth's), the nine entries go below the axes.
    names = [f"r{i}" for i in range(8)]
    for name in names:
        train_run(tmp_path, name)
    evaluate_run(tmp_path)
    dirs = [tmp_path / n for n in [*names, "pretrained"]]
    fig = by_stem(curve_figures.figures_for_runs(dirs, opts())[0])["validation"].figure
    ax = fig.axes[0]
    lines = {ln.get_label().split(" ")[0]: ln for ln in ax.get_lines()}
    curve_colours = {mcolors.to_hex(lines[n].get_color()) for n in names}
    assert len(curve_colours) == 8
    assert mcolors.to_hex(lines["pretrained"].get_color()) not in curve_colours
    FigureCanvasAgg(fig).draw()
    legend = ax.get_legend()
    assert len(legend.get_texts()) == 9
    assert legend.get_window_extent().y1 <= ax.get_window_extent().y0
    # A few entries stay inside the axes, and the single reference keeps its purple.
    fig = by_stem(curve_figures.figures_for_runs(dirs[:2] + dirs[-1:], opts())[0])
    ax = fig["validation"].figure.axes[0]
    FigureCanvasAgg(ax.figure).draw()
    middle = ax.get_legend().get_window_extent().get_points().mean(axis=0)
    assert ax.get_window_extent().contains(*middle)
    ref = next(ln for ln in ax.get_lines() if ln.get_label().startswith("pretrained"))
    assert mcolors.to_hex(ref.get_color()) == mcolors.to_hex("tab:purple")


def test_figure_16_maximum_is_the_best_episode_unless_asked_for_the_best_seed(tmp_path):
    # Two seeds, two evaluations of three episodes each, and a frozen agent's 2 x 4.
    scores = {0: [[0, 10, 20], [30, 90, 0]], 1: [[5, 5, 5], [60, 60, 60]]}
    seeds = {
        s: (
            episode_rows("tr", "train", s),
            [
                dict(eval_rows("tr", "train", s, [0.0])[0], eval_index=i, train_step=i * 1000,
                     eval_episode=e, score=float(x))
                for i, ep in enumerate(per) for e, x in enumerate(ep)
            ],
        )
        for s, per in scores.items()
    }  # fmt: skip
    run = write_run(tmp_path, "tr", "train", seeds)
    ref_rows = {
        s: (None, [dict(eval_rows("po", "evaluate", s, [0.0])[0], eval_episode=e, score=float(x))
                   for e, x in enumerate(xs)])
        for s, xs in {0: [0, 0, 0, 400], 1: [100, 100, 100, 100]}.items()
    }  # fmt: skip
    ref = write_run(tmp_path, "po", "evaluate", ref_rows)

    def max_line(options):
        d = by_stem(curve_figures.figures_for_runs([run, ref], options)[0])["validation-max"]
        ax = d.figure.axes[0]
        curve = next(ln for ln in ax.get_lines() if ln.get_label().startswith("tr"))
        level = next(ln for ln in ax.get_lines() if ln.get_label().startswith("pretrained"))
        return list(curve.get_ydata()), level.get_ydata()[0], level.get_label(), d.data

    ys, level, label, data = max_line(opts())
    assert ys == [20.0, 90.0]  # the best single episode of either seed
    assert level == 400.0 and label == "pretrained only (best episode across seeds)"
    assert list(data[data["kind"] == "curve"]["max_episode"]) == [20.0, 90.0]
    ys, level, label, _ = max_line(opts(maximum="seed"))
    assert ys == [10.0, 60.0]  # seed 0's mean 10 beats seed 1's 5; then 60 beats 40
    assert level == 100.0 and label == "pretrained only (best seed's mean)"
    with pytest.raises(QdError, match="--max: expected one of episode, seed"):
        opts(maximum="best")


def test_finetune_without_pretrain_run_falls_back_with_a_note(tmp_path):
    ft = train_run(tmp_path, "ft", "finetune", meta={"from": str(tmp_path / "gone")})
    drawn, notes = curve_figures.figures_for_runs([ft], opts())
    data = by_stem(drawn)["validation"].data
    np.testing.assert_allclose(data["offset"], 5 * PRETRAIN_STEPS)
    assert len(notes) == 1 and "not found" in notes[0] and "5000" in notes[0]


def test_pretrain_run_found_beside_the_finetune_run(tmp_path):
    pretrain_run(tmp_path, "pre", modules=("ammo", "shooting"))  # 2 modules x 1000 steps
    ft = train_run(tmp_path, "ft", "finetune", meta={"from": "somewhere/else/pre"})
    drawn, notes = curve_figures.figures_for_runs([ft], opts())
    assert notes == []
    np.testing.assert_allclose(by_stem(drawn)["validation"].data["offset"], 2 * PRETRAIN_STEPS)


def test_incompatible_eval_maps_name_both_runs(tmp_path):
    a = train_run(tmp_path, "a")
    b = train_run(tmp_path, "b", eval_map="deathmatch_practice")
    with pytest.raises(QdError, match=r"runs .*a and .*b were evaluated on different maps"):
        curve_figures.figures_for_runs([a, b], opts())


def test_write_drawn_data_files_match(tmp_path):
    drawn, _ = curve_figures.figures_for_runs([train_run(tmp_path / "r")], opts())
    files = write_drawn(drawn, tmp_path / "out", ("png",))
    names = {f.name for f in files}
    for stem in ("train-training", "train-training-minmax", "validation", "validation-max"):
        assert {f"{stem}.png", f"{stem}.parquet", f"{stem}.csv"} <= names
    csv = pd.read_csv(tmp_path / "out" / "validation.csv")
    pq = pd.read_parquet(tmp_path / "out" / "validation.parquet")
    np.testing.assert_allclose(csv["mean"], [0.0, 50.0, 200.0])
    np.testing.assert_allclose(pq["mean"], csv["mean"])
    assert (tmp_path / "out" / "train-training.png").stat().st_size > 10_000


# --------------------------------------------------------------------------- weights


def _weights_run(tmp_path, shooting_cells=None, changes=None) -> Path:
    cfg = override(load_config(REPO / "experiments" / "thesis.toml"), changes or {})
    run_dir = tmp_path / "ft"
    run_dir.mkdir(parents=True)
    (run_dir / "run.toml").write_text(
        tomli_w.dumps({"run": {"name": "ft", "method": "finetune"}, "config": config_to_dict(cfg)})
    )
    actions = cfg.game.actions
    cells = shooting_cells or feature_layout(cfg.modules["shooting"].grid, bias=False).n_cells
    w = np.arange(len(actions) * cells, dtype=float).reshape(len(actions), cells)
    e = cfg.modules["exploration"].grid
    rays = np.ones((len(actions), e.rays * e.bins + 1))
    path = run_dir / "seed=0" / "weights.npz"
    save_weights(
        path,
        actions,
        [ModuleWeights("shooting", w, False, "x"), ModuleWeights("exploration", rays, True, "y")],
    )
    return path


def test_weights_figures_polar_and_rays(tmp_path):
    path = _weights_run(tmp_path)
    d = by_stem(weight_figures.weights_figures(path))
    shoot = d["weights-ft-seed0-shooting"]
    polar = [ax for ax in shoot.figure.axes if ax.name == "polar"]
    assert len(polar) == 6  # one per action
    assert len([c for c in polar[0].collections if isinstance(c, QuadMesh)]) == 1
    assert len(shoot.data) == 6 * 60 and shoot.data["weight"].iloc[-1] == 6 * 60 - 1
    row = shoot.data.iloc[15 + 2]  # action 0, dist bin 1, angle bin 2
    assert (row["dist_bin"], row["angle_bin"], row["weight"]) == (1, 2, 17.0)
    expl = d["weights-ft-seed0-exploration"]
    assert len(expl.data) == 6 * 54 + 6  # the bias column as feature 54
    only = weight_figures.weights_figures(path, module="shooting")
    assert [x.stem for x in only] == ["weights-ft-seed0-shooting"]


def test_a_grid_with_layers_and_memory_draws_its_first_layer_in_view(tmp_path):
    changes = {
        "modules.shooting.grid.memory_steps": 10,  # 3 memory sectors: 4 x 18 cells
        "modules.shooting.grid.approach_radius": 64.0,  # 2 layers
    }
    path = _weights_run(tmp_path, changes=changes)
    shoot = by_stem(weight_figures.weights_figures(path))["weights-ft-seed0-shooting"]
    assert "layer 1 of 2, the sectors in view" in shoot.figure.texts[0].get_text()
    assert len(shoot.data) == 6 * 2 * 4 * 18  # every cell, with its layer
    row = shoot.data.iloc[72 + 18 + 16]  # action 0, layer 1, dist bin 1, memory sector 1
    assert (row["layer"], row["dist_bin"], row["angle_bin"], row["weight"]) == (1, 1, 16, 106)
    mesh = next(ax for ax in shoot.figure.axes if ax.name == "polar").collections[0]
    assert mesh.get_array().size == 4 * 15  # layer 1's 15 sectors in view, drawn


def test_wrong_shape_weights_are_refused(tmp_path):
    path = _weights_run(tmp_path, shooting_cells=50)
    with pytest.raises(QdError, match=r"'shooting' weights have shape \(6, 50\).*\(6, 60\)"):
        weight_figures.weights_figures(path)


# ------------------------------------------------------------------------------- CLI


@pytest.fixture
def cli():
    app = typer.Typer(cls=_QdGroup)
    register(app)

    def invoke(*args):
        return CliRunner().invoke(app, [str(a) for a in args])

    return invoke


def test_cli_plot_writes_and_lists_files(tmp_path, cli):
    run = train_run(tmp_path / "r")
    out = tmp_path / "figs"
    res = cli("plot", run, "--out", out, "--format", "png,svg", "--points", "4", "--ci", "t")
    assert res.exit_code == 0, res.output
    listed = [line.strip() for line in res.output.splitlines()[1:]]
    assert res.output.startswith(f"wrote {len(listed)} files:")
    assert len(listed) == 4 * 4 and all(Path(p).is_file() for p in listed)
    assert {Path(p).suffix for p in listed} == {".png", ".svg", ".parquet", ".csv"}
    assert (out / "validation.csv").is_file()


def test_cli_weights(tmp_path, cli):
    res = cli("plot", "--weights", _weights_run(tmp_path), "--module", "shooting",
              "--out", tmp_path / "w", "--format", "png")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert (tmp_path / "w" / "weights-ft-seed0-shooting.png").is_file()


def _one_error_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qd: error: "), res.output
    return lines[0]


def test_cli_errors_are_one_line(tmp_path, cli):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "run.toml").write_text(tomli_w.dumps({"run": {"method": "train"}}))
    assert "no episodes logs" in _one_error_line(cli("plot", empty, "--out", tmp_path / "o"))

    bad = train_run(tmp_path / "bad")
    log_path(bad, 1, EPISODES).write_bytes(b"this is not parquet")
    assert "corrupt Parquet" in _one_error_line(cli("plot", bad, "--out", tmp_path / "o"))

    a, b = train_run(tmp_path / "x", "a"), train_run(tmp_path / "y", "b", eval_map="other")
    line = _one_error_line(cli("plot", a, b, "--out", tmp_path / "o", "--format", "png"))
    assert str(a) in line and str(b) in line

    w = _weights_run(tmp_path / "wt", shooting_cells=7)
    assert "shape (6, 7)" in _one_error_line(cli("plot", "--weights", w, "--out", tmp_path / "o"))

    assert "--format" in _one_error_line(cli("plot", a, "--format", "gif"))
    assert "--points" in _one_error_line(cli("plot", a, "--points", "0"))
    assert "--ci" in _one_error_line(cli("plot", a, "--ci", "normal"))
    assert "no run directories" in _one_error_line(cli("plot"))
    assert "no such run directory" in _one_error_line(cli("plot", tmp_path / "nope"))
