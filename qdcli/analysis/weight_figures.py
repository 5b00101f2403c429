"""Figure 18: a weights file's module weights drawn as grids, one panel per action."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from qdcli.agent.features import feature_layout, grid_shape
from qdcli.analysis import plots
from qdcli.analysis.drawn import Drawn, PlotResult, write_drawn
from qdcli.config import Config, DistanceGrid, ObjectGrid, load_config
from qdcli.errors import QdError
from qdcli.run.folder.run_toml import has_run_toml, read_run_toml


def _weights_config(path: Path, config: Path | None) -> tuple[Config, str]:
    if config is not None:
        return load_config(config), str(config)
    run_dir = path.resolve().parent.parent
    if not has_run_toml(run_dir):
        raise QdError(
            f"{path}: no run.toml two levels up ({run_dir}/run.toml) to read the grid "
            "shapes from; pass --config"
        )
    cfg = read_run_toml(run_dir).config
    if cfg is None:
        raise QdError(f"{run_dir}/run.toml: has no [config] to read grid shapes from")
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
    the config's grid is refused with one line. A grid with layers (approach layer,
    split) or memory sectors is drawn by its first layer's cells in view (the title says
    so); the data table holds every cell, with its layer.
    """
    from qdcli.agent.weights import load_weights

    path = Path(path)
    wf = load_weights(path)
    cfg, source = _weights_config(path, config)
    if module is not None and module not in wf.modules:
        raise QdError(
            f"--module: {path} has no weights for {module!r} (it has {', '.join(wf.modules)})"
        )
    fov = cfg.game.fov
    actions = list(wf.actions)
    out = []
    for name in [module] if module else list(wf.modules):
        mw = wf.modules[name]
        if name not in cfg.modules:
            raise QdError(f"{source}: no grid for module {name!r} (weights file {path})")
        grid = cfg.modules[name].grid
        layout = feature_layout(grid, bias=False)  # the weights' columns, as the agent's
        cells = layout.n_cells
        if isinstance(grid, DistanceGrid):
            shape = f"rays={grid.rays} x bins={grid.bins}"
        else:
            shape = f"n_dist={grid.n_dist} x n_angle={grid.n_angle}"
        w = mw.weights
        if w.shape[0] != len(actions) or w.shape[1] not in (cells, cells + 1):
            raise QdError(
                f"{path}: module {name!r} weights have shape {w.shape}, but {source} gives "
                f"a {shape} grid: expected ({len(actions)}, {cells}) or "
                f"({len(actions)}, {cells + 1}) with bias"
            )
        stem, words = _weights_source(path)
        what = "block of the monolithic agent's joint Q" if wf.joint else "module weights"
        stem, title = f"{stem}-{name}", f"{name} {what} ({words})"
        layers, rows, columns = grid_shape(grid)
        memory = isinstance(grid, ObjectGrid) and grid.memory_bins > 0
        drawn = w
        if layers > 1 or memory:  # layer 1's cells in view are drawn; the data has them all
            first = w[:, :cells].reshape(len(actions), layers, rows, columns)[:, 0]
            if memory:
                first = first[:, :, : grid.n_angle]
            drawn = np.concatenate((first.reshape(len(actions), -1), w[:, cells:]), axis=1)
            title += f"; layer 1 of {layers}" + (", the sectors in view" if memory else "")
        if isinstance(grid, DistanceGrid):
            fig = plots.weights_rays(
                drawn,
                rays=grid.rays,
                bins=grid.bins,
                max_dist=grid.max_dist,
                action_names=actions,
                title=title,
            )
            a_idx, layer, ray, dbin = np.unravel_index(
                np.arange(len(actions) * cells), (len(actions), layers, rows, columns)
            )
            cols = {"ray": ray, "dist_bin": dbin}
        else:
            fig = plots.weights_polar(
                drawn,
                n_dist=grid.n_dist,
                n_angle=grid.n_angle,
                fov=fov,
                max_r=grid.max_r,
                action_names=actions,
                title=title,
            )
            a_idx, layer, dbin, abin = np.unravel_index(
                np.arange(len(actions) * cells), (len(actions), layers, rows, columns)
            )
            cols = {"dist_bin": dbin, "angle_bin": abin}
        if layers > 1:
            cols["layer"] = layer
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
