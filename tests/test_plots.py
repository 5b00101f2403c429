"""Tests of qdcli.plots: the artists each function draws, and atomic saving."""

import numpy as np
import pytest
from matplotlib.collections import PolyCollection, QuadMesh
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from qdcli.analysis import plots
from qdcli.errors import QdError

X = np.array([0.0, 1e5, 2e5, 3e5])
MEAN = np.array([1.0, 2.0, 3.0, 4.0])
LO, HI = MEAN - 0.5, MEAN + 0.5
ACTIONS = ["ATTACK", "TURN_LEFT", "TURN_RIGHT"]


def _legend_texts(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_curve_draws_line_band_and_labels():
    ax = plots.curve(None, X, MEAN, LO, HI, label="rotation", title="Validation")
    assert isinstance(ax.figure, Figure)
    (line,) = ax.get_lines()
    np.testing.assert_array_equal(line.get_xdata(), X)
    np.testing.assert_array_equal(line.get_ydata(), MEAN)
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1
    # The band spans exactly [lo, hi]: its vertices' y range.
    ys = bands[0].get_paths()[0].vertices[:, 1]
    assert ys.min() == pytest.approx(0.5) and ys.max() == pytest.approx(4.5)
    assert bands[0].get_facecolor()[0][:3] == pytest.approx(
        np.array(plots.mcolors.to_rgb(line.get_color()))
    )
    assert ax.get_xlabel() == plots.STEP_LABEL and ax.get_ylabel() == plots.SCORE_LABEL
    assert ax.get_title() == "Validation"
    assert _legend_texts(ax) == ["rotation"]


def test_curve_composes_on_one_axes_with_offset_and_minmax():
    ax = plots.curve(None, X, MEAN, LO, HI, label="a", ylabel="reward")
    out = plots.curve(ax, X, MEAN, LO, HI, label="b", x_offset=1e6, minmax=(LO - 1, HI + 1))
    assert out is ax
    assert len(ax.get_lines()) == 1 + 3  # a's mean; b's mean, min, max
    assert len(ax.collections) == 2
    np.testing.assert_array_equal(ax.get_lines()[1].get_xdata(), X + 1e6)
    assert [ln.get_linestyle() for ln in ax.get_lines()[2:]] == ["--", "--"]
    assert ax.get_ylabel() == "reward"  # a later call keeps an earlier explicit label
    assert _legend_texts(ax) == ["a", "b", "b min/max"]
    assert ax.get_xlim()[1] >= 1.3e6


def test_curve_leaves_a_gap_where_bounds_are_nan():
    lo, hi = LO.copy(), HI.copy()
    lo[0] = hi[0] = np.nan
    ax = plots.curve(None, X, MEAN, lo, hi, label="a")
    xs = ax.collections[0].get_paths()[0].vertices[:, 0]
    assert xs.min() == pytest.approx(1e5)


def test_curve_without_band_and_shape_errors():
    ax = plots.curve(None, X, MEAN, label="bare")
    assert len(ax.collections) == 0
    with pytest.raises(QdError, match=r"mean must have shape \(4,\)"):
        plots.curve(None, X, MEAN[:3], label="bad")


def test_hline_band_draws_line_and_span():
    ax = plots.hline_band(None, 10.0, 8.0, 12.0, label="pretrained only")
    (line,) = ax.get_lines()
    assert list(line.get_ydata()) == [10.0, 10.0]
    (span,) = ax.patches
    assert isinstance(span, Rectangle)
    assert (span.get_y(), span.get_y() + span.get_height()) == (8.0, 12.0)
    assert _legend_texts(ax) == ["pretrained only"]
    bare = plots.hline_band(None, 10.0, label="ref")
    assert len(bare.patches) == 0


def test_max_lines_one_per_method_plus_reference():
    curves = {"full task": (X, MEAN), "finetune": (X, MEAN * 2)}
    ax = plots.max_lines(None, curves, offsets={"finetune": 1e6}, reference=9.0)
    lines = ax.get_lines()
    assert len(lines) == 3
    np.testing.assert_array_equal(lines[1].get_xdata(), X + 1e6)
    assert _legend_texts(ax) == ["full task", "finetune", "pretrained only"]
    assert ax.get_ylabel() == "max score" and ax.get_title()


def test_rotation_panels_one_titled_panel_per_map():
    per_map = {m: (X, MEAN, LO, HI) for m in ["health", "ammo", "armor", "shooting"]}
    fig = plots.rotation_panels(per_map, ncols=3, suptitle="Task rotation")
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in visible] == list(per_map)
    assert len(fig.axes) == 6  # 2 x 3 grid, 2 hidden
    assert all(len(ax.get_lines()) == 1 and len(ax.collections) == 1 for ax in visible)
    assert fig.get_suptitle() == "Task rotation"


def test_rotation_panels_on_given_axes_and_errors():
    fig = Figure()
    axes = fig.subplots(1, 2)
    out = plots.rotation_panels({"a": (X, MEAN, LO, HI)}, axes=list(axes))
    assert out is fig and axes[0].get_title() == "a" and not axes[1].get_lines()
    with pytest.raises(QdError, match="at least one map"):
        plots.rotation_panels({})
    with pytest.raises(QdError, match="1 axes for 2 maps"):
        plots.rotation_panels({"a": (X, MEAN, LO, HI), "b": (X, MEAN, LO, HI)}, axes=[axes[0]])


def test_weights_polar_cells_follow_the_index_convention():
    n_dist, n_angle = 2, 3
    w = np.zeros((3, n_dist * n_angle + 1))
    w[0, 0 * n_angle + 0] = 5.0  # ATTACK: nearest ring, leftmost sector
    w[1, 1 * n_angle + 2] = -5.0  # TURN_LEFT: farthest ring, rightmost sector
    w[:, -1] = [0.1, 0.2, 0.3]  # bias column: not drawn
    fig = plots.weights_polar(
        w, n_dist=n_dist, n_angle=n_angle, fov=90, max_r=600, action_names=ACTIONS
    )
    panels = [ax for ax in fig.axes if ax.name == "polar"]
    assert [ax.get_title().split()[0] for ax in panels] == ACTIONS
    assert "bias 0.1" in panels[0].get_title()
    meshes = [next(c for c in ax.collections if isinstance(c, QuadMesh)) for ax in panels]
    c0 = meshes[0].get_array().reshape(n_dist, n_angle)
    c1 = meshes[1].get_array().reshape(n_dist, n_angle)
    # Mesh columns run in increasing theta (right to left), so leftmost = last column.
    assert c0[0, -1] == 5.0 and np.count_nonzero(c0) == 1
    assert c1[1, 0] == -5.0 and np.count_nonzero(c1) == 1
    theta = meshes[0].get_coordinates()[0, :, 0]
    np.testing.assert_allclose(theta, np.radians([-45, -15, 15, 45]))
    assert panels[0].get_rmax() == 600
    assert len(fig.axes) == 4  # 3 panels + 1 shared colorbar
    assert meshes[0].norm.vmin == -5.0 and meshes[0].norm.vmax == 5.0
    assert meshes[0].norm is meshes[1].norm or meshes[1].norm.vmax == 5.0


def test_weights_polar_without_bias_and_fixed_colour_range():
    w = np.ones((3, 4))
    fig = plots.weights_polar(
        w, n_dist=2, n_angle=2, fov=60, max_r=1, action_names=ACTIONS, vlim=(0.0, 2.0)
    )
    mesh = next(c for c in fig.axes[0].collections if isinstance(c, QuadMesh))
    assert (mesh.norm.vmin, mesh.norm.vmax) == (0.0, 2.0)
    assert fig.axes[0].get_title() == "ATTACK"


@pytest.mark.parametrize("shape", [(3, 5), (3, 8), (2, 6), (18,)])
def test_weights_polar_wrong_shape_names_expected(shape):
    with pytest.raises(QdError, match=r"expected \(3, 6\) or \(3, 7\)"):
        plots.weights_polar(
            np.ones(shape), n_dist=2, n_angle=3, fov=90, max_r=1, action_names=ACTIONS
        )


def test_weights_rays_heatmap_orientation():
    rays, bins = 4, 3
    w = np.zeros((3, rays * bins))
    w[2, 1 * bins + 2] = 7.0  # TURN_RIGHT: ray 1, farthest bin
    fig = plots.weights_rays(w, rays=rays, bins=bins, max_dist=300, action_names=ACTIONS)
    ax = fig.axes[2]
    assert ax.get_title() == "TURN_RIGHT"
    assert ax.get_xlabel().startswith("ray") and ax.get_ylabel().startswith("distance")
    cells = ax.collections[0].get_array().reshape(bins, rays)
    assert cells[2, 1] == 7.0 and np.count_nonzero(cells) == 1
    assert ax.get_ylim() == (0.0, 300.0)
    assert len(fig.axes) == 4
    with pytest.raises(QdError, match=r"expected \(3, 12\) or \(3, 13\)"):
        plots.weights_rays(np.ones((3, 11)), rays=rays, bins=bins, max_dist=1, action_names=ACTIONS)


def test_save_writes_valid_files_atomically(tmp_path):
    ax = plots.curve(plots.new_axes((3, 2)), X, MEAN, LO, HI, label="a")
    paths = plots.save(ax.figure, tmp_path / "sub" / "fig")
    assert paths == [tmp_path / "sub" / "fig.png", tmp_path / "sub" / "fig.svg"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = paths[1].read_text()
    assert "<svg" in svg and svg.rstrip().endswith("</svg>")
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["fig.png", "fig.svg"]


def test_save_failure_leaves_no_temp_file_and_keeps_old_figure(tmp_path):
    ax = plots.curve(plots.new_axes((3, 2)), X, MEAN, LO, HI, label="a")
    old = tmp_path / "fig.png"
    old.write_bytes(b"old")
    with pytest.raises(ValueError):
        plots.save(ax.figure, tmp_path / "fig", formats=("png_not_a_format",))
    plots.save(ax.figure, tmp_path / "fig", formats=())
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]
    assert old.read_bytes() == b"old"
