"""Run directories -> the thesis's figures (section 7, Figures 7-16 and 18) and their data.

This is the layer between the logs and the drawing primitives: it reads runs
(`logs.read_run`, columns pruned), aggregates them with `qdcli.stats` (the seed is the
unit of replication: episodes are averaged within a seed and a step bin first) and
draws with `qdcli.plots`. Every figure is returned as a `Drawn` (stem, Figure, tidy
DataFrame of exactly the numbers drawn) so tests can check numbers and artists without
touching the disk; `write_drawn` saves the images plus `<stem>.parquet`/`<stem>.csv`.

Which figures a run gives (method from its run.toml):
    pretrain             <run>-pretrain: one panel per module, its score on its own map
    train, finetune      <run>-training (mean, 95% CI; Figs 7, 11), <run>-training-minmax
                         (mean with min/max across seeds; Figs 8, 12)
    rotate, finetune_rotate
                         <run>-rotation: one panel per task map (Figs 9, 13), and
                         <run>-training(-minmax) on the full-task map (Figs 10, 14)
    all but pretrain     validation, validation-max: every run's evaluation score vs
                         training step in one axes (Figs 15, 16); finetune runs shifted
                         right by their pretraining steps, evaluate runs (a frozen agent,
                         e.g. the pretrained one) as a horizontal reference line.
Weights files give weights-<run>-seed<k>-<module> (Fig 18).
"""

from __future__ import annotations

import io
import math
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from qdcli.analysis import plots, stats
from qdcli.atomic import write_bytes
from qdcli.config import MODULE_NAMES
from qdcli.errors import QdError
from qdcli.run.logs import EPISODES, EVALS, read_run, run_files
from qdcli.run.plan import read_run_toml

FORMATS = ("png", "svg", "pdf")
STEP_LABEL = "learning steps"
ROTATION_METHODS = ("rotate", "finetune_rotate")
FINETUNE_METHODS = ("finetune", "finetune_rotate")
CURVE_COLUMNS = ("step", "mean", "lo", "hi", "min", "max", "seeds")
_EPISODE_COLUMNS = ["seed", "phase", "map", "step_end", "score", "end_reason"]
_EVAL_COLUMNS = ["seed", "phase", "map", "eval_index", "train_step", "score"]


@dataclass(frozen=True)
class Options:
    """How curves are aggregated; the same options give the same numbers."""

    points: int = 100  # points of the common step grid of a training curve
    ci: str = "bootstrap"  # "bootstrap" (percentile, over seeds) or "t"
    seed: int = 0  # random state of the bootstrap (a fresh generator per curve)
    n_boot: int = 2000
    confidence: float = 0.95

    def __post_init__(self) -> None:
        if self.points < 1:
            raise QdError(f"--points: must be >= 1, got {self.points}")
        if self.ci not in stats.METHODS:
            raise QdError(f"--ci: expected one of {', '.join(stats.METHODS)}, got {self.ci!r}")

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.seed)

    @property
    def band(self) -> str:
        return f"{self.confidence:.0%} CI"


@dataclass(frozen=True)
class Run:
    path: Path
    name: str
    method: str
    meta: dict  # run.toml's [run] table
    config: dict  # run.toml's [config] table (the resolved config)


@dataclass
class Drawn:
    """One figure and the tidy table of the numbers it shows."""

    stem: str
    figure: Figure
    data: pd.DataFrame


@dataclass
class PlotResult:
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # things the user should know


# ------------------------------------------------------------------------------ runs


def load_run(path: Path) -> Run:
    """A run directory's identity: name, method, [run] and [config] tables of run.toml.

    Raises QdError if it is not a directory or has neither a run.toml nor any logs (a
    run.toml-less folder of logs is accepted; its method is read from the logs).
    """
    path = Path(path)
    if not path.is_dir():
        raise QdError(f"{path}: no such run directory")
    if (path / "run.toml").is_file():
        toml = read_run_toml(path)
        meta, config = toml.get("run", {}), toml.get("config", {})
        method = meta.get("method")
    else:
        meta, config, method = {}, {}, None
    if not method:
        table = EPISODES if run_files(path, EPISODES) else EVALS
        methods = read_run(path, table, ["method"])["method"].unique()
        if len(methods) != 1:
            raise QdError(f"{path}: logs hold methods {sorted(methods)}; expected exactly one")
        method = str(methods[0])
    return Run(path, meta.get("name") or path.name, method, meta, config)


def read_episodes(run: Run) -> pd.DataFrame:
    """A run's complete training episodes. An episode cut short by the end of the step
    budget (end_reason "budget") is left out: its partial score is not an episode's."""
    df = read_run(run.path, EPISODES, _EPISODE_COLUMNS)
    if df.empty:
        raise QdError(f"{run.path}: episode logs hold no rows")
    if "end_reason" in df:
        df = df[df["end_reason"] != "budget"].reset_index(drop=True)
    return df


def read_evals(run: Run) -> pd.DataFrame:
    df = read_run(run.path, EVALS, _EVAL_COLUMNS)
    if df.empty:
        raise QdError(f"{run.path}: evaluation logs hold no rows")
    return df


def pretrain_offset(run: Run) -> tuple[int, str | None]:
    """Learning steps a finetune run's weights had before it started (Figure 15's shift).

    = the --from pretrain run's methods.pretrain.steps x its number of modules (each
    module is one phase with its own step counter). If that run.toml is not found (the
    stored path, or a sibling of this run with the same name), falls back to this run's
    own config methods.pretrain.steps x 5 and returns a note saying so.
    """
    src = run.meta.get("from")
    if src:
        for cand in (Path(src), run.path.parent / Path(src).name):
            if (cand / "run.toml").is_file():
                toml = read_run_toml(cand)
                steps = toml.get("config", {}).get("methods", {}).get("pretrain", {}).get("steps")
                if steps is not None:
                    modules = toml.get("run", {}).get("modules") or MODULE_NAMES
                    return int(steps) * len(modules), None
    steps = run.config.get("methods", {}).get("pretrain", {}).get("steps")
    where = f"pretrain run {src!r} not found" if src else "no --from run recorded"
    if steps is None:
        return 0, f"{run.name}: {where} and no methods.pretrain.steps in its config: not shifted"
    offset = int(steps) * len(MODULE_NAMES)
    return offset, (
        f"{run.name}: {where}; shifted by its config's methods.pretrain.steps x "
        f"{len(MODULE_NAMES)} = {offset} steps"
    )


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
    per-seed mean evaluation score at each evaluation; step = train_step + offset."""
    index, steps, _, matrix = eval_matrix(evals)
    mean, lo, hi = stats.mean_ci(
        matrix,
        confidence=options.confidence,
        method=options.ci,
        n_boot=options.n_boot,
        rng=options.rng(),
    )
    mn, mx = stats.min_max(matrix)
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
            "seeds": np.sum(~np.isnan(matrix), axis=0),
        }
    )


def reference_level(evals: pd.DataFrame, options: Options) -> dict[str, float]:
    """A frozen agent's level (the pretrained-only line): mean over seeds of each seed's
    mean score, with its CI across seeds; with a single seed the episodes are the unit.
    Also the best seed's mean (`max`, Figure 16) and the counts."""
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
    """Figures 7/11 (mean + CI band) and 8/10/12/14 (mean + min/max) of one curve."""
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
    spread = plots.curve(
        plots.new_axes(),
        x,
        frame["mean"].to_numpy(),
        label=f"mean ({n} seeds)",
        minmax=(frame["min"].to_numpy(), frame["max"].to_numpy()),
        title=f"{title}: mean and min/max across seeds",
        xlabel=STEP_LABEL,
        ylabel="episode score",
    )
    # plots.curve names the min/max pair after the mean's label; say what they are.
    spread.get_lines()[1].set_label(f"min / max across {n} seeds")
    spread.legend(loc="best", frameon=False, fontsize=plots.LEGEND_SIZE)
    data = _ident(run, frame, map=map_name)
    return [
        Drawn(f"{run.name}-training", band.figure, data),
        Drawn(f"{run.name}-training-minmax", spread.figure, data),
    ]


def _map_order(run: Run, present: Iterable[str]) -> list[str]:
    present = list(dict.fromkeys(present))
    planned = run.config.get("methods", {}).get(run.method, {}).get("maps", [])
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
    full = run.config.get("methods", {}).get("train", {}).get("maps", [None])[0]
    full = full if full in frames else maps[-1]
    return out + _training_pair(run, frames[full], full, options)


def pretrain_figure(run: Run, episodes: pd.DataFrame, options: Options) -> Drawn:
    """One panel per pretrained module: its score on its own map vs its own steps."""
    phases = [p for p in MODULE_NAMES if p in set(episodes["phase"])]
    phases += [p for p in episodes["phase"].unique() if p not in phases]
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


def validation_figures(
    runs: Sequence[Run], evals: dict[str, pd.DataFrame], options: Options
) -> tuple[list[Drawn], list[str]]:
    """Figures 15 and 16 from the evaluation logs of non-pretrain runs.

    runs: train/rotate/finetune/finetune_rotate runs (curves) and evaluate runs
    (horizontal reference lines); evals: run name -> its evaluation rows.
    Returns ([validation, validation-max] or [] when there is no curve, notes).
    """
    map_name = _check_comparable(runs, evals)
    curves = [r for r in runs if r.method != "evaluate"]
    refs = [r for r in runs if r.method == "evaluate"]
    notes: list[str] = []
    if not curves:
        return [], [f"{r.name}: an evaluate run is drawn only as a reference line" for r in refs]
    mean_ax, max_ax = plots.new_axes((8.0, 5.0)), plots.new_axes((8.0, 5.0))
    frames, maxes = [], {}
    for i, run in enumerate(curves):
        offset = 0
        if run.method in FINETUNE_METHODS:
            offset, note = pretrain_offset(run)
            notes += [note] if note else []
        frame = eval_curve_frame(evals[run.name], options, offset)
        label = f"{run.name} ({run.method})" if run.name != run.method else run.name
        plots.curve(
            mean_ax,
            frame["step"].to_numpy(),
            frame["mean"].to_numpy(),
            frame["lo"].to_numpy(),
            frame["hi"].to_numpy(),
            label=f"{label}, {_seeds(frame)} seeds",
            color=f"C{i % 10}",
        )
        maxes[label] = (frame["step"].to_numpy(), frame["max"].to_numpy())
        frames.append(_ident(run, frame, map=map_name, kind="curve"))
    plots.max_lines(max_ax, maxes, title=None)
    for j, run in enumerate(refs):
        level = reference_level(evals[run.name], options)
        name = "pretrained only" if len(refs) == 1 else f"pretrained only ({run.name})"
        color = "tab:purple" if j == 0 else f"C{(len(curves) + j) % 10}"
        plots.hline_band(
            mean_ax,
            level["mean"],
            level["lo"],
            level["hi"],
            label=f"{name}, {options.band} ({level['seeds']} seeds, {level['episodes']} episodes)",
            color=color,
        )
        plots.hline_band(max_ax, level["max"], label=f"{name} (best seed)", color=color)
        ref = pd.DataFrame(
            {c: [level[c]] for c in ("mean", "lo", "hi", "max", "seeds", "episodes", "ci_unit")}
        )
        ref.insert(0, "step", math.nan)
        frames.append(_ident(run, ref, map=map_name, kind="reference"))
    data = pd.concat(frames, ignore_index=True)
    for ax, what in ((mean_ax, f"mean, {options.band} across seeds"), (max_ax, "best seed")):
        ax.set_title(f"Evaluation score on {map_name} ({what})", fontsize=plots.TITLE_SIZE)
        ax.set_xlabel(STEP_LABEL + " (finetuning shifted by its pretraining)", fontsize=10)
        ax.set_ylabel("mean evaluation score", fontsize=plots.LABEL_SIZE)
        # Legends were built before the reference lines were added: rebuild once.
        ax.legend(loc="best", frameon=False, fontsize=plots.LEGEND_SIZE)
    return [
        Drawn("validation", mean_ax.figure, data),
        Drawn("validation-max", max_ax.figure, data),
    ], notes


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
    for run in runs:
        if run.method == "pretrain":
            drawn.append(pretrain_figure(run, read_episodes(run), options))
            continue
        if run.method != "evaluate":
            drawn += training_figures(run, read_episodes(run), options)
        evals[run.name] = read_evals(run)
        compared.append(run)
    notes: list[str] = []
    if compared:
        more, notes = validation_figures(compared, evals, options)
        drawn += more
    return drawn, notes


# --------------------------------------------------------------------------- weights


def _weights_config(path: Path, config: Path | None) -> tuple[dict, str]:
    if config is not None:
        from qdcli.config import config_to_dict, load_config

        return config_to_dict(load_config(config)), str(config)
    run_dir = path.resolve().parent.parent
    if not (run_dir / "run.toml").is_file():
        raise QdError(
            f"{path}: no run.toml two levels up ({run_dir}/run.toml) to read the grid "
            "shapes from; pass --config"
        )
    cfg = read_run_toml(run_dir).get("config", {})
    if not cfg.get("modules"):
        raise QdError(f"{run_dir}/run.toml: has no [config.modules] to read grid shapes from")
    return cfg, str(run_dir / "run.toml")


def _weights_source(path: Path) -> tuple[str, str]:
    """(file stem, title words) for <run>/seed=<k>/weights.npz or any other file."""
    if path.parent.name.startswith("seed="):
        run, seed = path.parent.parent.name, path.parent.name.split("=", 1)[1]
        return f"weights-{run}-seed{seed}", f"run {run}, seed {seed}"
    return f"weights-{path.stem}", path.name


def weights_figures(
    path: Path, *, module: str | None = None, config: Path | None = None
) -> list[Drawn]:
    """Figure 18: one figure per module of a weights file, one panel per action.

    Object-grid modules are drawn as polar wedge grids (`plots.weights_polar`), the
    exploration module's distance grid as ray x distance heatmaps (`plots.weights_rays`).
    Grid shapes come from `config` (an experiment TOML) or the run.toml of the run the
    file belongs to (<run>/seed=<k>/weights.npz). A matrix whose shape does not fit
    the config's grid is refused with one line.
    """
    from qdcli.agent.weights import load_weights

    path = Path(path)
    wf = load_weights(path)
    cfg, source = _weights_config(path, config)
    if module is not None and module not in wf.modules:
        raise QdError(
            f"--module: {path} has no weights for {module!r} (it has {', '.join(wf.modules)})"
        )
    fov = float(cfg.get("game", {}).get("fov", 90.0))
    actions = list(wf.actions)
    out = []
    for name in [module] if module else list(wf.modules):
        mw = wf.modules[name]
        grid = cfg.get("modules", {}).get(name, {}).get("grid")
        if grid is None:
            raise QdError(f"{source}: no grid for module {name!r} (weights file {path})")
        if grid.get("type") == "distance":
            cells, shape = grid["rays"] * grid["bins"], f"rays={grid['rays']} x bins={grid['bins']}"
        else:
            cells = grid["n_dist"] * grid["n_angle"]
            shape = f"n_dist={grid['n_dist']} x n_angle={grid['n_angle']}"
        w = mw.weights
        if w.shape[0] != len(actions) or w.shape[1] not in (cells, cells + 1):
            raise QdError(
                f"{path}: module {name!r} weights have shape {w.shape}, but {source} gives "
                f"a {shape} grid: expected ({len(actions)}, {cells}) or "
                f"({len(actions)}, {cells + 1}) with bias"
            )
        stem, words = _weights_source(path)
        stem, title = f"{stem}-{name}", f"{name} module weights ({words})"
        if grid.get("type") == "distance":
            fig = plots.weights_rays(
                w,
                rays=grid["rays"],
                bins=grid["bins"],
                max_dist=grid["max_dist"],
                action_names=actions,
                title=title,
            )
            a_idx, ray, dbin = np.unravel_index(
                np.arange(len(actions) * cells), (len(actions), grid["rays"], grid["bins"])
            )
            cols = {"ray": ray, "dist_bin": dbin}
        else:
            fig = plots.weights_polar(
                w,
                n_dist=grid["n_dist"],
                n_angle=grid["n_angle"],
                fov=fov,
                max_r=grid["max_r"],
                action_names=actions,
                title=title,
            )
            a_idx, dbin, abin = np.unravel_index(
                np.arange(len(actions) * cells), (len(actions), grid["n_dist"], grid["n_angle"])
            )
            cols = {"dist_bin": dbin, "angle_bin": abin}
        data = pd.DataFrame(
            {
                "module": name,
                "action": np.asarray(actions)[a_idx],
                "feature": (np.arange(len(actions) * cells) % cells),
                **cols,
                "weight": w[:, :cells].ravel(),
            }
        )
        if w.shape[1] == cells + 1:
            bias = pd.DataFrame(
                {"module": name, "action": actions, "feature": cells, "weight": w[:, cells]}
            )
            data = pd.concat([data, bias], ignore_index=True)
        out.append(Drawn(stem, fig, data))
    return out


# ---------------------------------------------------------------------------- output


def parse_formats(text: str) -> tuple[str, ...]:
    fmts = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))
    bad = [f for f in fmts if f not in FORMATS]
    if not fmts or bad:
        raise QdError(
            f"--format: expected a comma-separated subset of {','.join(FORMATS)}, got {text!r}"
        )
    return fmts


def write_drawn(drawn: Sequence[Drawn], out: Path, formats: Sequence[str]) -> list[Path]:
    """Save every figure as <out>/<stem>.<fmt> and its data as <stem>.parquet and .csv."""
    out = Path(out)
    written: list[Path] = []
    for d in drawn:
        written += plots.save(d.figure, out / d.stem, formats)
        buf = io.BytesIO()
        d.data.to_parquet(buf, index=False)
        for suffix, payload in (
            (".parquet", buf.getvalue()),
            (".csv", d.data.to_csv(index=False).encode()),
        ):
            target = out / f"{d.stem}{suffix}"
            write_bytes(target, payload)
            target.chmod(0o644)
            written.append(target)
    return written


def plot_runs(
    run_dirs: Sequence[Path], out: Path, formats: Sequence[str], options: Options
) -> PlotResult:
    drawn, notes = figures_for_runs(run_dirs, options)
    return PlotResult(write_drawn(drawn, out, formats), notes)


def plot_weights(
    path: Path,
    out: Path,
    formats: Sequence[str],
    *,
    module: str | None = None,
    config: Path | None = None,
) -> PlotResult:
    return PlotResult(
        write_drawn(weights_figures(path, module=module, config=config), out, formats)
    )


# ----------------------------------------------------------------------------- bench


def _synthetic_episodes(n_episodes: int, seed: int, rng: np.random.Generator):
    import pyarrow as pa

    from qdcli.run.logs import EPISODE_SCHEMA

    steps = rng.integers(50, 250, n_episodes)
    end = np.cumsum(steps)
    cols = {}
    for f in EPISODE_SCHEMA:
        if pa.types.is_floating(f.type):
            cols[f.name] = rng.random(n_episodes)
        elif pa.types.is_integer(f.type):
            cols[f.name] = np.zeros(n_episodes, dtype=np.int64)
        else:
            cols[f.name] = np.full(n_episodes, "x", dtype=object)
    cols.update(
        run="bench",
        method="train",
        phase="train",
        map=np.full(n_episodes, "deathmatch_practice", dtype=object),
        seed=np.full(n_episodes, seed, dtype=np.int64),
        episode=np.arange(n_episodes, dtype=np.int64),
        step_start=end - steps,
        step_end=end,
        steps=steps,
        score=100.0 * rng.poisson(3.0 + 5.0 * end / end[-1]),
    )
    return pa.table(
        {
            k: (np.full(n_episodes, v, dtype=object) if isinstance(v, str) else v)
            for k, v in cols.items()
        },
        schema=EPISODE_SCHEMA,
    )


def bench_aggregation(n_seeds: int = 20, n_episodes: int = 100_000, points: int = 100) -> dict:
    """Time reading + aggregating one training curve of a synthetic run on disk.

    n_episodes per seed, every EPISODE_SCHEMA column filled (so column pruning matters).
    Returns {"rows", "read_s", "aggregate_s", "total_s"}; writing is not timed.
    """
    import pyarrow.parquet as pq

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="qd-bench-") as tmp:
        run_dir = Path(tmp) / "bench"
        for s in range(n_seeds):
            (run_dir / f"seed={s}").mkdir(parents=True)
            pq.write_table(
                _synthetic_episodes(n_episodes, s, rng), run_dir / f"seed={s}" / "episodes.parquet"
            )
        t0 = time.perf_counter()
        df = read_run(run_dir, EPISODES, _EPISODE_COLUMNS)
        t1 = time.perf_counter()
        frame = curve_frame(df, Options(points=points))
        t2 = time.perf_counter()
    assert len(frame) == points
    return {"rows": len(df), "read_s": t1 - t0, "aggregate_s": t2 - t1, "total_s": t2 - t0}
