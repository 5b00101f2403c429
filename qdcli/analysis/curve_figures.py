"""Run directories -> the thesis's figures (section 7, Figures 7-16 and 18) and their data.

This is the layer between the logs and the drawing primitives: it reads runs
(`logs.read_run`, columns pruned), aggregates them with `qdcli.analysis.stats` (the seed is the
unit of replication: episodes are averaged within a seed and a step bin first) and
draws with `qdcli.plots`. Every figure is returned as a `Drawn` (stem, Figure, tidy
DataFrame of exactly the numbers drawn) so tests can check numbers and artists without
touching the disk; `write_drawn` saves the images plus `<stem>.parquet`/`<stem>.csv`.

Which figures a run gives (method from its run.toml):
    pretrain             <run>-pretrain: one panel per module, its score on its own map
    train, finetune      <run>-training (mean, 95% CI; Figs 7, 11), <run>-training-minmax
                         (mean with the lowest and highest episode across seeds, or
                         the min/max of the seeds' means; Figs 8, 12)
    rotate, finetune_rotate
                         <run>-rotation: one panel per task map (Figs 9, 13), and
                         <run>-training(-minmax) on the full-task map (Figs 10, 14)
    all but pretrain     validation, validation-max: every run's evaluation score vs
                         training step in one axes (Figs 15, 16); finetune runs shifted
                         right by their pretraining steps, evaluate runs (a frozen agent,
                         e.g. the pretrained one) as a horizontal reference line.
                         validation-max: the best episode across seeds at each evaluation
                         (Options.maximum "episode", the thesis's) or the best seed's mean.
    finetune_modules     epsilon: their combined agents' evaluation scores vs finetuning
                         steps, one curve per run named by its ε (Fig 17), beside the
                         evaluate runs' levels; weights-<run>-seed<k>-<module> (Fig 18c).
Weights files are drawn by `weight_figures` (Fig 18).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from qdcli.analysis import plots, stats, weight_figures
from qdcli.analysis.drawn import Drawn, PlotResult, write_drawn
from qdcli.analysis.run_data import (
    FINETUNE_METHODS,
    ROTATION_METHODS,
    Run,
    load_run,
    pretrain_offset,
    read_episodes,
    read_evals,
    run_label,
)
from qdcli.errors import QdError

STEP_LABEL = "learning steps"

CURVE_COLUMNS = ("step", "mean", "lo", "hi", "min", "max", "min_episode", "max_episode", "seeds")

# Validation curves have few points and often lie on each other (e.g. two agents at 0):
# each gets its own marker as well as its colour.
CURVE_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")

LEGEND_INSIDE = 5  # a comparison figure's legend entries drawn inside its axes

MAXIMA = ("episode", "seed")  # Options.maximum
SPREADS = ("episode", "seed")  # Options.spread
_SPREAD_COLUMNS = {"episode": ("min_episode", "max_episode"), "seed": ("min", "max")}
_SPREAD_TITLES = {"episode": "lowest / highest episode", "seed": "min / max of seed means"}
_SPREAD_WORDS = {
    "episode": "lowest / highest episode across {n} seeds",
    "seed": "min / max of the {n} seeds' means",
}
_MAX_COLUMN = {"episode": "max_episode", "seed": "max"}
_MAX_WORDS = {"episode": "best episode across seeds", "seed": "best seed's mean"}
_MAX_YLABEL = {"episode": "best evaluation episode's score", "seed": "best seed's mean score"}


@dataclass(frozen=True)
class Options:
    """How curves are aggregated; the same options give the same numbers."""

    points: int = 100  # points of the common step grid of a training curve
    # "t" (Student's t across seeds) or "bootstrap" (percentile, over seeds: too narrow
    # for a handful of seeds, stats module docstring)
    ci: str = "t"
    seed: int = 0  # random state of the bootstrap (a fresh generator per curve)
    n_boot: int = 2000
    confidence: float = 0.95
    # Figure 16's maximum: "episode" = the best evaluation episode across seeds at each
    # evaluation (the thesis's: more episodes, a higher maximum); "seed" = the best
    # seed's mean score.
    maximum: str = "episode"
    # Figures 8/10/12/14's min/max lines: "episode" = the lowest and highest single
    # episode in each step bin across all seeds (the thesis's "highest and lowest scores
    # obtained each episode across runs"); "seed" = the min/max of the seeds' bin means.
    spread: str = "episode"

    def __post_init__(self) -> None:
        if self.points < 1:
            raise QdError(f"--points: must be >= 1, got {self.points}")
        if self.maximum not in MAXIMA:
            raise QdError(f"--max: expected one of {', '.join(MAXIMA)}, got {self.maximum!r}")
        if self.spread not in SPREADS:
            raise QdError(f"--spread: expected one of {', '.join(SPREADS)}, got {self.spread!r}")
        if self.ci not in stats.METHODS:
            raise QdError(f"--ci: expected one of {', '.join(stats.METHODS)}, got {self.ci!r}")

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.seed)

    @property
    def band(self) -> str:
        return f"{self.confidence:.0%} CI"


# ------------------------------------------------------------------------ aggregation


def curve_frame(
    episodes: pd.DataFrame, options: Options, *, max_step: float | None = None
) -> pd.DataFrame:
    """A training curve: episodes binned per seed by step_end onto a common grid.

    episodes: rows with seed, step_end, score (one phase: steps must share a counter).
    max_step: the grid's last edge (default: the largest step_end).
    Returns a DataFrame with CURVE_COLUMNS, one row per grid point that at least one
    seed has an episode in (`stats.aggregate_curve`).
    """
    if max_step is None:
        max_step = float(episodes["step_end"].max())
    grid = stats.common_grid(max_step, options.points)
    agg = stats.aggregate_curve(
        episodes["seed"].to_numpy(),
        episodes["step_end"].to_numpy(),
        episodes["score"].to_numpy(),
        grid,
        confidence=options.confidence,
        method=options.ci,
        n_boot=options.n_boot,
        rng=options.rng(),
    )
    frame = pd.DataFrame(agg)
    # Bins no seed reached (a grid finer than the episodes) would break the line into
    # invisible single points; the remaining points are still each bin's right edge.
    return frame[frame["seeds"] > 0].reset_index(drop=True)


def eval_matrix(evals: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-seed mean evaluation score at every evaluation.

    evals: rows with seed, eval_index, train_step, score (one phase).
    Returns (eval_index (points,), train_step (points,), seed_ids (seeds,),
    matrix (seeds, points)); NaN where a seed has not reached that evaluation.
    train_step of a point is the median over seeds (they evaluate at the same steps).
    """
    per = evals.groupby(["seed", "eval_index"], sort=True)["score"].mean().unstack("eval_index")
    steps = evals.groupby("eval_index", sort=True)["train_step"].median()
    return (
        per.columns.to_numpy(),
        steps.loc[per.columns].to_numpy(dtype=float),
        per.index.to_numpy(),
        per.to_numpy(dtype=float),
    )


def eval_curve_frame(evals: pd.DataFrame, options: Options, offset: float = 0.0) -> pd.DataFrame:
    """Validation curve (Figure 15/16 data): mean, CI and min/max across seeds of the
    per-seed mean evaluation score at each evaluation, and the best single episode
    across seeds (max_episode); step = train_step + offset."""
    index, steps, _, matrix = eval_matrix(evals)
    mean, lo, hi = stats.mean_ci(
        matrix,
        confidence=options.confidence,
        method=options.ci,
        n_boot=options.n_boot,
        rng=options.rng(),
    )
    mn, mx = stats.min_max(matrix)
    best_episode = evals.groupby("eval_index")["score"].max().reindex(index)
    return pd.DataFrame(
        {
            "eval_index": index,
            "train_step": steps,
            "offset": float(offset),
            "step": steps + offset,
            "mean": mean,
            "lo": lo,
            "hi": hi,
            "min": mn,
            "max": mx,
            "max_episode": best_episode.to_numpy(dtype=float),
            "seeds": np.sum(~np.isnan(matrix), axis=0),
        }
    )


def reference_level(evals: pd.DataFrame, options: Options) -> dict[str, float]:
    """A frozen agent's level (the pretrained-only line): mean over seeds of each seed's
    mean score, with its CI across seeds; with a single seed the episodes are the unit.
    Also the best seed's mean (`max`) and the best episode (`max_episode`) for Figure
    16, and the counts."""
    per_seed = evals.groupby("seed")["score"].mean().to_numpy(dtype=float)
    units = per_seed if per_seed.size >= 2 else evals["score"].to_numpy(dtype=float)
    mean, lo, hi = stats.mean_ci(
        units[:, None],
        confidence=options.confidence,
        method=options.ci,
        n_boot=options.n_boot,
        rng=options.rng(),
    )
    return {
        "mean": float(per_seed.mean()),
        "lo": float(lo[0]),
        "hi": float(hi[0]),
        "max": float(per_seed.max()),
        "max_episode": float(evals["score"].max()),
        "seeds": int(per_seed.size),
        "episodes": int(len(evals)),
        "ci_unit": "seed" if per_seed.size >= 2 else "episode",
    }


# --------------------------------------------------------------------------- figures


def _ident(run: Run, frame: pd.DataFrame, **cols) -> pd.DataFrame:
    frame = frame.copy()
    for i, (k, v) in enumerate({"run": run.name, "method": run.method, **cols}.items()):
        frame.insert(i, k, v)
    return frame


def _seeds(frame: pd.DataFrame) -> int:
    return int(frame["seeds"].max()) if len(frame) else 0


def _training_pair(run: Run, frame: pd.DataFrame, map_name: str, options: Options) -> list[Drawn]:
    """Figures 7/11 (mean + CI band) and 8/10/12/14 (mean + min/max, `Options.spread`)."""
    n = _seeds(frame)
    x = frame["step"].to_numpy()
    title = f"{run.name} ({run.method})\ntraining score on {map_name}"
    band = plots.curve(
        plots.new_axes(),
        x,
        frame["mean"].to_numpy(),
        frame["lo"].to_numpy(),
        frame["hi"].to_numpy(),
        label=f"mean, {options.band} ({n} seeds)",
        title=title,
        xlabel=STEP_LABEL,
        ylabel="episode score",
    )
    lo_col, hi_col = _SPREAD_COLUMNS[options.spread]
    words = _SPREAD_WORDS[options.spread].format(n=n)
    spread = plots.curve(
        plots.new_axes(),
        x,
        frame["mean"].to_numpy(),
        label=f"mean ({n} seeds)",
        minmax=(frame[lo_col].to_numpy(), frame[hi_col].to_numpy()),
        title=f"{title}: mean and {_SPREAD_TITLES[options.spread]}",
        xlabel=STEP_LABEL,
        ylabel="episode score",
    )
    # plots.curve names the min/max pair after the mean's label; say what they are.
    spread.get_lines()[1].set_label(words)
    spread.legend(loc="best", frameon=False, fontsize=plots.LEGEND_SIZE)
    data = _ident(run, frame, map=map_name)
    return [
        Drawn(f"{run.name}-training", band.figure, data),
        Drawn(f"{run.name}-training-minmax", spread.figure, data),
    ]


def _map_order(run: Run, present: Iterable[str]) -> list[str]:
    present = list(dict.fromkeys(present))
    method = run.config.methods.get(run.method) if run.config is not None else None
    planned = method.maps if method is not None else ()
    return [m for m in planned if m in present] + [m for m in present if m not in planned]


def training_figures(run: Run, episodes: pd.DataFrame, options: Options) -> list[Drawn]:
    """Training-score figures of a train/finetune/rotate/finetune_rotate run."""
    maps = _map_order(run, episodes["map"].unique())
    if len(maps) == 1 and run.method not in ROTATION_METHODS:
        return _training_pair(run, curve_frame(episodes, options), maps[0], options)
    # A rotation: every map on the same grid (one step counter), one panel each.
    max_step = float(episodes["step_end"].max())
    frames = {
        m: curve_frame(episodes[episodes["map"] == m], options, max_step=max_step) for m in maps
    }
    per_map = {
        m: tuple(f[c].to_numpy() for c in ("step", "mean", "lo", "hi")) for m, f in frames.items()
    }
    n = max(_seeds(f) for f in frames.values())
    fig = plots.rotation_panels(
        per_map,
        label=f"mean, {options.band}",
        suptitle=f"{run.name} ({run.method}): training score per task map ({n} seeds)",
    )
    for ax in fig.axes:
        if ax.get_visible():
            ax.set_xlabel(STEP_LABEL, fontsize=plots.LABEL_SIZE)
            ax.set_ylabel("episode score", fontsize=plots.LABEL_SIZE)
    data = pd.concat([_ident(run, f, map=m) for m, f in frames.items()], ignore_index=True)
    out = [Drawn(f"{run.name}-rotation", fig, data)]
    full = run.config.methods["train"].maps[0] if run.config is not None else None
    full = full if full in frames else maps[-1]
    return out + _training_pair(run, frames[full], full, options)


def pretrain_figure(run: Run, episodes: pd.DataFrame, options: Options) -> Drawn:
    """One panel per pretrained module: its score on its own map vs its own steps."""
    phases = list(episodes["phase"].unique())  # the run's modules, in the order it pretrained
    frames, per_panel = [], {}
    for phase in phases:
        rows = episodes[episodes["phase"] == phase]
        maps = ", ".join(rows["map"].unique())
        frame = curve_frame(rows, options)
        frames.append(_ident(run, frame, phase=phase, map=maps))
        title = f"{phase} on {maps}"
        per_panel[title] = tuple(frame[c].to_numpy() for c in ("step", "mean", "lo", "hi"))
    n = max(_seeds(f) for f in frames)
    fig = plots.rotation_panels(
        per_panel,
        label=f"mean, {options.band}",
        suptitle=f"{run.name} (pretrain): each module's score on its own map ({n} seeds)",
    )
    for ax in fig.axes:
        if ax.get_visible():
            ax.set_xlabel(f"{STEP_LABEL} of the module", fontsize=plots.LABEL_SIZE)
            ax.set_ylabel("episode score", fontsize=plots.LABEL_SIZE)
    return Drawn(f"{run.name}-pretrain", fig, pd.concat(frames, ignore_index=True))


def _curve_label(run: Run) -> str:
    """A curve's legend: the run's label (with what its `set` changes), else its name
    and method."""
    label = run_label(run)
    if label == run.name and run.name != run.method:
        return f"{run.name} ({run.method})"
    return label


def _check_comparable(runs: Sequence[Run], evals: dict[str, pd.DataFrame]) -> str:
    """All compared runs must be evaluated on the same map(s); returns their names."""
    first, first_maps = None, None
    for run in runs:
        maps = tuple(sorted(evals[run.name]["map"].unique()))
        if first is None:
            first, first_maps = run, maps
        elif maps != first_maps:
            raise QdError(
                f"runs {first.path} and {run.path} were evaluated on different maps "
                f"({', '.join(first_maps)} vs {', '.join(maps)}); plot them separately"
            )
    return ", ".join(first_maps or ())


def _curve_styles(curves: Sequence[Run]) -> tuple[list[dict], int]:
    """Colour, marker and line style of each validation curve, and the colours used.

    One arbitrator (the thesis's grids): a colour and a marker per curve. Several (e.g.
    experiments/arbitrators.toml): a colour per arbitrator, the line style and marker by
    where it started (solid, circles: from scratch; dashed, squares: finetuned from the
    pretrained modules), so each arbitrator reads as one colour."""
    agents = [r.config.agent.arbitrator if r.config is not None else "" for r in curves]
    kinds = list(dict.fromkeys(agents))
    if len(kinds) < 2:
        styles = [
            {"color": f"C{i % 10}", "marker": CURVE_MARKERS[i % len(CURVE_MARKERS)], "ls": "-"}
            for i in range(len(curves))
        ]
        return styles, len(curves)
    styles = []
    for run, agent in zip(curves, agents, strict=True):
        tuned = run.method in FINETUNE_METHODS
        styles.append(
            {"color": f"C{kinds.index(agent) % 10}", "marker": "s" if tuned else "o",
             "ls": "--" if tuned else "-"}
        )  # fmt: skip
    return styles, len(kinds)


# Figure 15's finetune curves start after their pretraining; when that leaves more than this
# share of the x axis empty between the from-scratch and the shifted curves, the axis is
# broken into two panels (medium grid: 3e5 steps of training, then 1.5e6 of pretraining).
EMPTY_AXIS = 0.5


def _axis_segments(frames: Sequence[pd.DataFrame]) -> list[tuple[float, float]] | None:
    """Two x ranges (unshifted curves, shifted curves) when the gap between them is more
    than EMPTY_AXIS of the whole axis, else None (one panel)."""
    plain = [f["step"] for f in frames if (f["offset"] == 0).all()]
    moved = [f["step"] for f in frames if (f["offset"] > 0).any()]
    if not plain or not moved:
        return None
    a0, a1 = min(x.min() for x in plain), max(x.max() for x in plain)
    b0, b1 = min(x.min() for x in moved), max(x.max() for x in moved)
    span = max(a1, b1) - min(a0, b0)
    if b0 <= a1 or span <= 0 or (b0 - a1) / span <= EMPTY_AXIS:
        return None
    return [(a0, a1), (b0, b1)]


def _comparison_axes(segments: list[tuple[float, float]] | None) -> list:
    """One axes, or two side by side sharing y with a broken x axis between them."""
    if segments is None:
        return [plots.new_axes((8.0, 5.0))]
    widths = [max(hi - lo, 1.0) for lo, hi in segments]
    ratios = [max(w / sum(widths), 0.3) for w in widths]  # a short segment stays readable
    fig = Figure(figsize=(9.0, 5.0), layout="constrained")
    axes = list(fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": ratios}))
    for ax, (lo, hi), w in zip(axes, segments, widths, strict=True):
        pad = 0.05 * w
        ax.set_xlim(lo - pad, hi + pad)
    axes[0].spines["right"].set_visible(False)
    axes[1].spines["left"].set_visible(False)
    axes[1].tick_params(left=False, labelleft=False)
    # The usual "//" marks where the axis is cut.
    marks = {"marker": [(-1, -1.5), (1, 1.5)], "markersize": 10, "linestyle": "none",
             "color": "k", "mec": "k", "mew": 1, "clip_on": False}  # fmt: skip
    axes[0].plot([1, 1], [0, 1], transform=axes[0].transAxes, **marks)
    axes[1].plot([0, 0], [0, 1], transform=axes[1].transAxes, **marks)
    return axes


def _shift_words(frames: Sequence[pd.DataFrame]) -> str:
    """Figure 15's x label addition: which shift (docs/choices.md, "Figure 15's shift")."""
    offsets = sorted({float(f["offset"].iloc[0]) for f in frames if len(f)} - {0.0})
    if not offsets:
        return ""
    steps = ", ".join(f"{o:,.0f}" for o in offsets)
    return f" (finetune curves shifted by their modules' pretraining steps: {steps})"


def validation_figures(
    runs: Sequence[Run], evals: dict[str, pd.DataFrame], options: Options
) -> tuple[list[Drawn], list[str]]:
    """Figures 15 and 16 from the evaluation logs of non-pretrain runs.

    runs: train/rotate/finetune/finetune_rotate runs (curves) and evaluate runs
    (horizontal reference lines); evals: run name -> its evaluation rows.
    Finetune curves are shifted right by all their modules' pretraining steps (steps x
    modules: the learning the agent had before, thesis Figure 15); when that leaves most
    of the axis empty the figures get two panels (`_axis_segments`).
    Returns ([validation, validation-max] or [] when there is no curve, notes).
    """
    map_name = _check_comparable(runs, evals)
    # finetune_modules runs are drawn apart, against each other (epsilon_figure).
    curves = [r for r in runs if r.method not in ("evaluate", "finetune_modules")]
    refs = [r for r in runs if r.method == "evaluate"]
    notes: list[str] = []
    if not curves:
        return [], [f"{r.name}: an evaluate run is drawn only as a reference line" for r in refs]
    styles, colours_used = _curve_styles(curves)
    curve_frames = []
    for run in curves:
        offset = 0
        if run.method in FINETUNE_METHODS:
            offset, note = pretrain_offset(run)
            notes += [note] if note else []
        curve_frames.append(eval_curve_frame(evals[run.name], options, offset))
    segments = _axis_segments(curve_frames)
    mean_axes, max_axes = _comparison_axes(segments), _comparison_axes(segments)
    frames, maxes, max_styles = [], {}, {}
    for run, frame, style in zip(curves, curve_frames, styles, strict=True):
        label = _curve_label(run)
        for ax in mean_axes:  # every curve on every panel; each panel's limits pick
            plots.curve(
                ax,
                frame["step"].to_numpy(),
                frame["mean"].to_numpy(),
                frame["lo"].to_numpy(),
                frame["hi"].to_numpy(),
                label=f"{label}, {_seeds(frame)} seeds",
                color=style["color"],
                marker=style["marker"],
                linestyle=style["ls"],
            )
        maxes[label] = (frame["step"].to_numpy(), frame[_MAX_COLUMN[options.maximum]].to_numpy())
        max_styles[label] = style
        frames.append(_ident(run, frame, map=map_name, kind="curve"))
    for ax in max_axes:
        plots.max_lines(ax, maxes, title=None, styles=max_styles)
    max_words = _MAX_WORDS[options.maximum]
    for name, color, level, frame in _references(refs, evals, options, map_name, colours_used):
        for ax in mean_axes:
            _reference_band(ax, name, color, level, options)
        for ax in max_axes:
            plots.hline_band(
                ax, level[_MAX_COLUMN[options.maximum]], label=f"{name} ({max_words})", color=color
            )
        frames.append(frame)
    data = pd.concat(frames, ignore_index=True)
    xlabel = STEP_LABEL + _shift_words(curve_frames)
    for axes, what, ylabel in (
        (mean_axes, f"mean, {options.band} across seeds", "mean evaluation score"),
        (max_axes, max_words, _MAX_YLABEL[options.maximum]),
    ):
        title = f"Evaluation score on {map_name} ({what})"
        for ax in axes:
            ax.set_xlabel("")
            ax.set_ylabel("")
            ax.set_title("")
        if len(axes) == 1:
            axes[0].set_title(title, fontsize=plots.TITLE_SIZE)
            axes[0].set_xlabel(xlabel, fontsize=10)
        else:  # one title and x label for the two panels of a broken axis
            axes[0].figure.suptitle(title, fontsize=plots.TITLE_SIZE)
            axes[0].figure.supxlabel(xlabel + ", axis broken", fontsize=10)
            if axes[1].get_legend() is not None:
                axes[1].get_legend().remove()
        axes[0].set_ylabel(ylabel, fontsize=plots.LABEL_SIZE)
        # Legends were built before the reference lines were added: rebuild once.
        _comparison_legend(axes[0], len(curves) + len(refs))
    return [
        Drawn("validation", mean_axes[0].figure, data),
        Drawn("validation-max", max_axes[0].figure, data),
    ], notes


def _comparison_legend(ax, entries: int) -> None:
    """The legend inside the axes for a few entries; below them, in two columns, for
    more than LEGEND_INSIDE (a grid's eight curves would cover the curves)."""
    if entries <= LEGEND_INSIDE:
        ax.legend(loc="best", frameon=False, fontsize=plots.LEGEND_SIZE)
        return
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False,
              fontsize=plots.LEGEND_SIZE)  # fmt: skip
    ax.figure.set_size_inches(9.0, 5.0 + 0.25 * math.ceil(entries / 2))


def _references(
    refs: Sequence[Run], evals: dict[str, pd.DataFrame], options: Options, map_name: str, after: int
) -> list[tuple[str, str, dict, pd.DataFrame]]:
    """(legend name, colour, level, data rows) of each frozen-agent reference line;
    `after`: how many curves use the first colours."""
    out = []
    for j, run in enumerate(refs):
        level = reference_level(evals[run.name], options)
        name = "pretrained only" if len(refs) == 1 else f"pretrained only ({run.name})"
        # tab:purple is the 5th curve's colour (C4): with 5 or more curves, the next free one.
        color = "tab:purple" if j == 0 and after <= 4 else f"C{(after + j) % 10}"
        columns = ("mean", "lo", "hi", "max", "max_episode", "seeds", "episodes", "ci_unit")
        ref = pd.DataFrame({c: [level[c]] for c in columns})
        ref.insert(0, "step", math.nan)
        out.append((name, color, level, _ident(run, ref, map=map_name, kind="reference")))
    return out


def _reference_band(ax, name: str, color: str, level: dict, options: Options) -> None:
    plots.hline_band(
        ax,
        level["mean"],
        level["lo"],
        level["hi"],
        label=f"{name}, {options.band} ({level['seeds']} seeds, {level['episodes']} episodes)",
        color=color,
    )


def _epsilon_text(run: Run) -> str:
    """A finetune_modules run's exploration: "ε = 0.05", or its schedule's two ends."""
    method = run.config.methods.get("finetune_modules") if run.config is not None else None
    if method is None:
        return run_label(run)
    start, end = method.epsilon.start, method.epsilon.end
    return f"ε = {end:.2f}" if start == end else f"ε {start:.2f} → {end:.2f}"


def epsilon_figure(
    runs: Sequence[Run], refs: Sequence[Run], evals: dict[str, pd.DataFrame], options: Options
) -> Drawn:
    """Figure 17: finetune_modules runs (modules finetuned alone), each its combined
    agent's evaluation score (mean, CI across seeds) vs finetuning steps, one curve per
    run named by its ε; frozen agents (pretrained only) as reference bands."""
    map_name = _check_comparable([*runs, *refs], evals)
    ax = plots.new_axes((8.0, 5.0))
    frames = []
    what = sorted(
        {
            (", ".join(r.meta.get("modules", [])) or "modules",
             ", ".join(r.config.methods["finetune_modules"].maps) if r.config else "")
            for r in runs
        }
    )  # fmt: skip
    for i, run in enumerate(runs):
        frame = eval_curve_frame(evals[run.name], options)
        label = _epsilon_text(run)
        if len(what) > 1:
            label += f" ({run.name})"
        plots.curve(
            ax,
            frame["train_step"].to_numpy(),
            frame["mean"].to_numpy(),
            frame["lo"].to_numpy(),
            frame["hi"].to_numpy(),
            label=f"{label}, {_seeds(frame)} seeds",
            color=f"C{i % 10}",
        )
        frames.append(_ident(run, frame, map=map_name, kind="curve", label=_epsilon_text(run)))
    for name, color, level, frame in _references(refs, evals, options, map_name, len(runs)):
        _reference_band(ax, name, color, level, options)
        frames.append(frame)
    alone = "; ".join(f"{mods} finetuned alone on {maps}" for mods, maps in what)
    ax.set_title(
        f"{alone}\nthe combined agent on {map_name} (mean, {options.band} across seeds)",
        fontsize=plots.TITLE_SIZE,
    )
    ax.set_xlabel(f"{STEP_LABEL} of finetuning", fontsize=10)
    ax.set_ylabel("mean evaluation score", fontsize=plots.LABEL_SIZE)
    ax.legend(loc="best", frameon=False, fontsize=plots.LEGEND_SIZE)
    return Drawn("epsilon", ax.figure, pd.concat(frames, ignore_index=True))


def finetuned_weights_figures(run: Run) -> list[Drawn]:
    """Figure 18(c): the finetuned modules' weights of a finetune_modules run, from its
    first finished seed."""
    files = sorted(run.path.glob("seed=*/weights.npz"), key=lambda p: int(p.parent.name[5:]))
    if not files:
        return []
    out = []
    for module in run.meta.get("modules", []):
        out += weight_figures.weights_figures(files[0], module=module)
    return out


def figures_for_runs(run_dirs: Sequence[Path], options: Options) -> tuple[list[Drawn], list[str]]:
    """Every figure the given runs support (see the module docstring), and notes."""
    if not run_dirs:
        raise QdError("no run directories given (qd plot RUN... or --weights FILE)")
    runs = [load_run(p) for p in run_dirs]
    seen: dict[str, Path] = {}
    for run in runs:
        if run.name in seen:
            raise QdError(f"runs {seen[run.name]} and {run.path} have the same name {run.name!r}")
        seen[run.name] = run.path
    drawn: list[Drawn] = []
    compared, evals = [], {}
    notes: list[str] = []
    for run in runs:
        episodes = read_episodes(run) if run.method != "evaluate" else None
        if episodes is not None and episodes.empty:
            # Every episode was cut by the step budget (a tiny run): no training curve.
            notes.append(f"{run.name}: no complete training episode, no training figure")
        elif run.method == "pretrain":
            drawn.append(pretrain_figure(run, episodes, options))
        elif episodes is not None:
            drawn += training_figures(run, episodes, options)
        if run.method != "pretrain":
            evals[run.name] = read_evals(run)
            compared.append(run)
    if compared:
        more, more_notes = validation_figures(compared, evals, options)
        drawn += more
        notes += more_notes
    alone = [r for r in compared if r.method == "finetune_modules"]
    if alone:
        refs = [r for r in compared if r.method == "evaluate"]
        drawn.append(epsilon_figure(alone, refs, evals, options))
        for run in alone:
            drawn += finetuned_weights_figures(run)
    return drawn, notes


def plot_runs(
    run_dirs: Sequence[Path], out: Path, formats: Sequence[str], options: Options
) -> PlotResult:
    drawn, notes = figures_for_runs(run_dirs, options)
    return PlotResult(write_drawn(drawn, out, formats), notes)
