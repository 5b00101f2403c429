"""The thesis's figures (section 7, Figures 7-18) as composable matplotlib drawing functions.

Curve functions take an `ax` (None = a new figure), draw on it and return it, so one
figure can hold several methods; grid functions build and return a whole Figure.
Figures are `matplotlib.figure.Figure` objects made without pyplot: no global state, no
GUI, safe in worker processes. Nothing here reads files; `save` is the one writer.

Inputs are the (points,) arrays that `qdcli.analysis.stats` returns (NaN = no data there).
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib import colors as mcolors
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from qdcli.atomic import write_bytes
from qdcli.errors import QdError

STEP_LABEL = "training step"
SCORE_LABEL = "score"
BAND_ALPHA = 0.25
# Font sizes in points, set per artist rather than through rcParams so importing this
# module changes nothing global; chosen to stay legible when shrunk into a page column.
TITLE_SIZE, LABEL_SIZE, TICK_SIZE, LEGEND_SIZE = 12, 11, 9, 9


# ------------------------------------------------------------------------ helpers


def new_axes(figsize: tuple[float, float] = (7.0, 4.5)) -> Axes:
    """One fresh Axes on its own constrained-layout Figure (`ax.figure` to save it)."""
    return Figure(figsize=figsize, layout="constrained").add_subplot()


def _label_axes(
    ax: Axes, *, title: str | None, xlabel: str | None, ylabel: str | None, steps: bool
) -> None:
    """Set labels only where given or still empty, so later calls don't undo earlier ones."""
    if title is not None:
        ax.set_title(title, fontsize=TITLE_SIZE)
    if xlabel is not None or not ax.get_xlabel():
        ax.set_xlabel(xlabel or STEP_LABEL, fontsize=LABEL_SIZE)
    if ylabel is not None or not ax.get_ylabel():
        ax.set_ylabel(ylabel or SCORE_LABEL, fontsize=LABEL_SIZE)
    ax.tick_params(labelsize=TICK_SIZE)
    if steps:
        # Steps run into the millions; one "1e6" offset reads better than 7-digit ticks.
        # (plain text: mathtext tick labels made drawing a figure 2-3x slower, SVG most)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useMathText=False)
    ax.grid(True, alpha=0.3)
    if any(not h.get_label().startswith("_") for h in ax.get_legend_handles_labels()[0]):
        ax.legend(loc="best", frameon=False, fontsize=LEGEND_SIZE)


def _vector(name: str, a, n: int | None = None) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 1 or (n is not None and a.size != n):
        want = f"({n},)" if n is not None else "1-D"
        raise QdError(f"{name} must have shape {want}, got {a.shape}")
    return a


# ------------------------------------------------------------------------ curves


def curve(
    ax: Axes | None,
    x: np.ndarray,
    mean: np.ndarray,
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
    *,
    label: str,
    color: str | None = None,
    marker: str | None = None,
    linestyle: str = "-",
    minmax: tuple[np.ndarray, np.ndarray] | None = None,
    x_offset: float = 0.0,
    title: str | None = None,
    xlabel: str | None = None,
    ylabel: str | None = None,
) -> Axes:
    """Mean learning curve with its shaded confidence band (Figures 7, 8, 10-12, 14, 15, 17).

    x: (points,) training steps; mean, lo, hi: (points,) from `stats.mean_ci` (lo/hi may
    be None for a bare line). marker: a matplotlib marker at every point (None: none),
    so curves on the same values stay apart; linestyle: the mean line's. minmax: optional
    (min, max) across seeds, each (points,), drawn as thin dashed lines in the same colour
    (Figure 10). x_offset
    shifts the curve right, e.g. by the pretraining steps for finetuning methods (Figure 15).
    Draws 1 line (+2 for minmax) and 1 PolyCollection for the band. Returns ax.
    """
    ax = new_axes() if ax is None else ax
    x = _vector("x", x) + x_offset
    mean = _vector("mean", mean, x.size)
    (line,) = ax.plot(x, mean, lw=2.0, color=color, marker=marker, ms=6, ls=linestyle, label=label)
    color = line.get_color()
    if lo is not None and hi is not None:
        lo, hi = _vector("lo", lo, x.size), _vector("hi", hi, x.size)
        # NaN bounds (points with < 2 seeds) leave a gap instead of a fake zero width.
        ax.fill_between(
            x,
            lo,
            hi,
            where=~(np.isnan(lo) | np.isnan(hi)),
            color=color,
            alpha=BAND_ALPHA,
            linewidth=0,
            interpolate=False,
        )
    if minmax is not None:
        mn, mx = (_vector(n, a, x.size) for n, a in zip(("min", "max"), minmax, strict=True))
        ax.plot(x, mn, ls="--", lw=1.0, color=color, label=f"{label} min/max")
        ax.plot(x, mx, ls="--", lw=1.0, color=color, label="_nolegend_")
    _label_axes(ax, title=title, xlabel=xlabel, ylabel=ylabel, steps=True)
    return ax


def hline_band(
    ax: Axes | None,
    y: float,
    lo: float | None = None,
    hi: float | None = None,
    *,
    label: str,
    color: str | None = "tab:purple",
) -> Axes:
    """A constant reference level with its band: the pretrained-only agent (Figures 15, 16).

    y: the mean score; lo, hi: its interval (omit both for a bare line, as in Figure 16).
    Draws 1 horizontal line and, with bounds, 1 horizontal span patch. Returns ax.
    """
    ax = new_axes() if ax is None else ax
    line = ax.axhline(y, lw=2.0, ls="-.", color=color, label=label)
    if lo is not None and hi is not None and np.isfinite(lo) and np.isfinite(hi):
        ax.axhspan(lo, hi, color=line.get_color(), alpha=BAND_ALPHA, linewidth=0)
    _label_axes(ax, title=None, xlabel=None, ylabel=None, steps=True)
    return ax


def final_scores(
    labels: Sequence[str],
    mean: Sequence[float],
    lo: Sequence[float],
    hi: Sequence[float],
    *,
    baseline: str,
    title: str,
    xlabel: str = "final score",
) -> Figure:
    """Each row's final score as a dot with its interval (top to bottom in the given order)
    and a dashed line at the `baseline` row's mean. Rows are ~0.35 inch each."""
    n = len(labels)
    fig = Figure(figsize=(7.0, 1.2 + 0.35 * n), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(n)[::-1]
    mean, lo, hi = (np.asarray(v, float) for v in (mean, lo, hi))
    err = np.vstack([mean - np.where(np.isfinite(lo), lo, mean),
                     np.where(np.isfinite(hi), hi, mean) - mean])  # fmt: skip
    colours = ["tab:red" if lb == baseline else "tab:blue" for lb in labels]
    for yi, m, e0, e1, c in zip(y, mean, err[0], err[1], colours, strict=True):
        ax.errorbar(m, yi, xerr=[[e0], [e1]], fmt="o", color=c, capsize=3, lw=1.5)
    ax.axvline(mean[list(labels).index(baseline)], color="tab:red", ls="--", lw=1.0,
               label=f"{baseline} (mean)")  # fmt: skip
    ax.set_yticks(y, labels, fontsize=TICK_SIZE)
    ax.set_ylim(-0.7, n - 0.3)
    ax.grid(axis="x", alpha=0.3)
    ax.set_xlabel(xlabel, fontsize=LABEL_SIZE)
    ax.set_title(title, fontsize=TITLE_SIZE)
    ax.legend(fontsize=TICK_SIZE, loc="lower right")
    return fig


def max_lines(
    ax: Axes | None,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    offsets: Mapping[str, float] | None = None,
    reference: float | None = None,
    reference_label: str = "pretrained only",
    title: str | None = "Maximum validation score across seeds",
    styles: Mapping[str, Mapping] | None = None,
) -> Axes:
    """Best seed's validation score over training, one line per method (Figure 16).

    curves: method -> (x (points,), max (points,)), the max from `stats.min_max`.
    offsets: method -> steps to shift it right (finetuning after pretraining).
    styles: method -> matplotlib line keywords (color, marker, ls), so that a method
    looks the same here as in Figure 15; default: the next colour, marker "o".
    reference: the pretrained-only agent's max, drawn as a horizontal line.
    Draws one marked line per method (+1 reference line). Returns ax.
    """
    ax = new_axes() if ax is None else ax
    offsets = offsets or {}
    for name, (x, mx) in curves.items():
        x = _vector("x", x) + offsets.get(name, 0.0)
        style = {"marker": "o", **(styles or {}).get(name, {})}
        ax.plot(x, _vector("max", mx, x.size), lw=1.8, ms=3, label=name, **style)
    if reference is not None:
        hline_band(ax, reference, label=reference_label)
    _label_axes(ax, title=title, xlabel=None, ylabel="max score", steps=True)
    return ax


def rotation_panels(
    per_map: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    *,
    axes: Sequence[Axes] | None = None,
    label: str = "mean (95% CI)",
    color: str | None = None,
    ncols: int = 3,
    suptitle: str | None = None,
) -> Figure:
    """One learning-curve panel per task map of a rotation (Figures 9, 13).

    per_map: map name -> (x, mean, lo, hi), each (points,). axes: panels to draw on (at
    least len(per_map)); None = a new figure with `ncols` columns, spare panels hidden.
    Each panel is titled with its map. Returns the Figure.
    """
    if not per_map:
        raise QdError("rotation_panels needs at least one map")
    n = len(per_map)
    if axes is None:
        ncols = min(ncols, n)
        nrows = math.ceil(n / ncols)
        fig = Figure(figsize=(4.2 * ncols, 3.2 * nrows), layout="constrained")
        grid = fig.subplots(nrows, ncols, squeeze=False)
        axes = list(grid.ravel())
        for spare in axes[n:]:
            spare.set_visible(False)
    elif len(axes) < n:
        raise QdError(f"rotation_panels got {len(axes)} axes for {n} maps")
    for ax, (name, (x, mean, lo, hi)) in zip(axes, per_map.items(), strict=False):
        curve(ax, x, mean, lo, hi, label=label, color=color, title=name)
    fig = axes[0].figure
    if suptitle is not None:
        fig.suptitle(suptitle, fontsize=TITLE_SIZE + 1)
    return fig


# ------------------------------------------------------------------------ weights


def _weight_grid(
    weights: np.ndarray, n_actions: int, cells: int, what: str
) -> tuple[np.ndarray, np.ndarray | None]:
    """Split (n_actions, cells[+1]) weights into the grid part and the bias column."""
    w = np.asarray(weights, dtype=float)
    if w.ndim != 2 or w.shape[0] != n_actions or w.shape[1] not in (cells, cells + 1):
        raise QdError(
            f"weights have shape {w.shape}; expected ({n_actions}, {cells}) or "
            f"({n_actions}, {cells + 1}) with a bias column ({what})"
        )
    return w[:, :cells], (w[:, cells] if w.shape[1] == cells + 1 else None)


def _norm(values: np.ndarray, vlim: tuple[float, float] | None):
    """A shared colour scale: diverging around 0 when weights have both signs."""
    lo, hi = vlim if vlim is not None else (float(np.nanmin(values)), float(np.nanmax(values)))
    if lo == hi:
        lo, hi = lo - 0.5, hi + 0.5
    if lo < 0 < hi:
        m = max(-lo, hi)
        return mcolors.Normalize(-m, m), "RdBu_r"
    return mcolors.Normalize(lo, hi), "viridis"


def _panel_grid(n: int, ncols: int, cell: tuple[float, float], **subplot_kw):
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(cell[0] * ncols + 1.2, cell[1] * nrows + 0.6), layout="constrained")
    axes = list(fig.subplots(nrows, ncols, squeeze=False, subplot_kw=subplot_kw).ravel())
    for spare in axes[n:]:
        spare.set_visible(False)
    return fig, axes[:n]


def _title(name: str, bias: np.ndarray | None, a: int) -> str:
    return name if bias is None else f"{name}  (bias {bias[a]:.3g})"


def weights_polar(
    weights: np.ndarray,
    *,
    n_dist: int,
    n_angle: int,
    fov: float,
    max_r: float,
    action_names: Sequence[str],
    title: str | None = None,
    vlim: tuple[float, float] | None = None,
    ncols: int = 3,
) -> Figure:
    """An object-grid module's weights, one polar wedge grid per action (Figure 18).

    weights: (n_actions, n_dist * n_angle) or with one extra trailing bias column
    (not drawn; shown in the panel title). Feature index = dist_bin * n_angle +
    angle_bin; distance bins split [0, max_r] evenly; angle bin 0 is the leftmost,
    starting at +fov/2 (degrees, counter-clockwise positive as in the game), so the
    panels look like the player's view from above with forward pointing up.
    vlim: a fixed (min, max) colour range, to compare figures (Figure 18a-c); default
    is this array's range. One colorbar is shared by all panels. Returns the Figure.
    """
    n_actions = len(action_names)
    grid, bias = _weight_grid(
        weights,
        n_actions,
        n_dist * n_angle,
        f"n_actions={n_actions}, n_dist={n_dist}, n_angle={n_angle}",
    )
    norm, cmap = _norm(grid, vlim)
    half = math.radians(fov) / 2
    # pcolormesh wants increasing angles; increasing theta = from the right edge (-fov/2)
    # leftwards, so columns are reversed to put angle bin 0 at +fov/2.
    theta = np.linspace(-half, half, n_angle + 1)
    r = np.linspace(0.0, max_r, n_dist + 1)
    fig, axes = _panel_grid(n_actions, ncols, (3.2, 3.0), projection="polar")
    mesh = None
    for a, ax in enumerate(axes):
        cells = grid[a].reshape(n_dist, n_angle)[:, ::-1]
        mesh = ax.pcolormesh(theta, r, cells, cmap=cmap, norm=norm, edgecolors="0.6", lw=0.3)
        ax.set_theta_zero_location("N")  # straight ahead points up
        ax.set_thetamin(-fov / 2)
        ax.set_thetamax(fov / 2)
        ax.set_rlim(0, max_r)
        # The mesh edges already show the cells; the polar grid would cut across them.
        ax.grid(False)
        ax.set_thetagrids([-fov / 2, 0, fov / 2], [f"{-fov / 2:g}°", "0°", f"+{fov / 2:g}°"])
        ax.set_rticks(r[:: max(1, n_dist // 4)][1:])
        ax.set_title(_title(action_names[a], bias, a), fontsize=TITLE_SIZE)
        ax.tick_params(labelsize=TICK_SIZE)
    fig.colorbar(mesh, ax=axes, label="weight", shrink=0.8)
    head = title or "Object-grid weights"
    fig.suptitle(
        f"{head}\nforward = up, + angles to the left; rings = distance 0-{max_r:g} map units",
        fontsize=TITLE_SIZE,
    )
    return fig


def weights_rays(
    weights: np.ndarray,
    *,
    rays: int,
    bins: int,
    max_dist: float,
    action_names: Sequence[str],
    title: str | None = None,
    vlim: tuple[float, float] | None = None,
    ncols: int = 3,
) -> Figure:
    """The exploration module's distance-grid weights, one heatmap per action.

    weights: (n_actions, rays * bins) or with one extra trailing bias column.
    Feature index = ray * bins + dist_bin; ray 0 is the leftmost depth sample on the
    screen row; distance bins split [0, max_dist] evenly (the last also holds farther).
    Panels: x = ray (left to right as on screen), y = distance bin (near at the bottom).
    One colorbar is shared by all panels. Returns the Figure.
    """
    n_actions = len(action_names)
    grid, bias = _weight_grid(
        weights, n_actions, rays * bins, f"n_actions={n_actions}, rays={rays}, bins={bins}"
    )
    norm, cmap = _norm(grid, vlim)
    x = np.arange(rays + 1) - 0.5
    y = np.linspace(0.0, max_dist, bins + 1)
    fig, axes = _panel_grid(n_actions, ncols, (3.2, 2.6))
    mesh = None
    for a, ax in enumerate(axes):
        cells = grid[a].reshape(rays, bins).T  # rows = distance bins, columns = rays
        mesh = ax.pcolormesh(x, y, cells, cmap=cmap, norm=norm)
        ax.set_title(_title(action_names[a], bias, a), fontsize=TITLE_SIZE)
        ax.set_xlabel("ray (left to right)", fontsize=LABEL_SIZE)
        ax.set_ylabel("distance (map units)", fontsize=LABEL_SIZE)
        ax.tick_params(labelsize=TICK_SIZE)
    fig.colorbar(mesh, ax=axes, label="weight", shrink=0.8)
    fig.suptitle(title or f"Distance-grid weights ({rays} rays x {bins} bins)", fontsize=TITLE_SIZE)
    return fig


# ------------------------------------------------------------------------ output


def save(
    fig: Figure, path_stem: str | os.PathLike, formats: Sequence[str] = ("png", "svg")
) -> list[Path]:
    """Write `fig` as <path_stem>.<fmt> for each format; returns the written paths.

    Each file is written to a temporary file in the same directory and renamed into
    place, so a crash or a concurrent reader never sees a half-written figure.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        target = stem.with_name(f"{stem.name}.{fmt}")
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=150)
        write_bytes(target, buf.getvalue())
        written.append(target)
    return written
