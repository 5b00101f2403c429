"""Top view of a map source as a PNG (like the thesis's Figures 5 and 6).

Draws floors, walls (one-sided lines) and obstacles, items by kind, placed
monsters, monster spawn spots and player starts (with their facing), a legend and a
scale bar. Works from the source, so it needs no engine.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from qdcli.world.mapsource import MapSource  # noqa: E402
from qdcli.world.udmf import level_from_rooms  # noqa: E402

# kind -> (label, colour, marker); colours tell the five item kinds apart in print.
STYLE = {
    "medikit": ("Medikit", "#d62728", "P"),
    "shell": ("Shell", "#ff9f1c", "o"),
    "shellbox": ("ShellBox", "#8c564b", "s"),
    "green_armor": ("GreenArmor", "#2ca02c", "D"),
    "blue_armor": ("BlueArmor", "#1f77b4", "D"),
    "imp": ("Imp", "#9467bd", "X"),
    "passive_imp": ("PassiveImp", "#9467bd", "X"),
}


def draw(src: MapSource, ax=None):
    """Draw `src` on `ax` (a new figure if None) and return the axes."""
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 7))
    for room in src.rooms:
        ax.add_patch(Polygon(room.outline, closed=True, fc="#f2f2f2", ec="none", zorder=0))
        for hole in room.holes:
            ax.add_patch(Polygon(hole, closed=True, fc="#555555", ec="none", zorder=1))
    level = level_from_rooms(list(src.rooms))
    for line in level.lines:
        (x1, y1), (x2, y2) = level.vertices[line.v1], level.vertices[line.v2]
        if line.back < 0:
            ax.plot([x1, x2], [y1, y2], color="black", lw=1.6, zorder=2, solid_capstyle="round")
    for kind, (label, colour, marker) in STYLE.items():
        pts = [(t.x, t.y) for t in src.things if t.kind == kind]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(
                xs,
                ys,
                c=colour,
                marker=marker,
                s=55,
                zorder=4,
                ec="black",
                lw=0.5,
                label=f"{label} ({len(pts)})",
            )
    if src.spawner:
        xs, ys, _ = zip(*src.spawner.spots, strict=True)
        ax.scatter(
            xs,
            ys,
            marker="^",
            s=90,
            fc="none",
            ec="#9467bd",
            lw=1.8,
            zorder=4,
            label=f"imp spawn spot ({len(xs)})",
        )
    xs, ys, angles = zip(*src.starts, strict=True)
    ax.scatter(
        xs,
        ys,
        marker="*",
        s=160,
        c="#17becf",
        ec="black",
        lw=0.6,
        zorder=5,
        label=f"player start ({len(xs)})",
    )
    for x, y, a in src.starts:
        ax.annotate(
            "",
            xy=(x + 160 * math.cos(math.radians(a)), y + 160 * math.sin(math.radians(a))),
            xytext=(x, y),
            arrowprops={"arrowstyle": "->", "color": "#17becf", "lw": 1.5},
            zorder=5,
        )
    x0, y0, x1, y1 = src.bounds()
    pad = 0.04 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - 3 * pad, y1 + pad)
    bar = 500  # map units
    bx, by = x0, y0 - 2 * pad
    ax.plot([bx, bx + bar], [by, by], color="black", lw=3)
    ax.text(bx + bar / 2, by + 0.4 * pad, f"{bar} map units", ha="center", va="bottom", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.set_title(f"{src.name}: {x1 - x0} x {y1 - y0} map units\n{src.purpose}", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    return ax


def save_png(src: MapSource, out: str | Path) -> Path:
    """Draw `src` into the PNG file `out` (folders created); returns the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ax = draw(src)
    fig = ax.figure
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
