"""`qd replay`: parse options, call qdcli.video.render_video, print what was written."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from qdcli.errors import QdError
from qdcli.run.loop.trace import default_trace_path


def replay(
    demo: Annotated[Path, typer.Argument(help="Engine demo (.lmp) from `qd evaluate --record`.")],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Video to write: .mp4, or .gif. Default: DEMO as .mp4."),
    ] = None,
    trace: Annotated[
        Path | None,
        typer.Option("--trace", help="Step trace for the overlay. Default: DEMO's .trace.csv."),
    ] = None,
    wad: Annotated[
        Path | None, typer.Option("--wad", help="Map WAD. Default: the trace header's.")
    ] = None,
    lump: Annotated[
        str | None, typer.Option("--lump", help="Map lump. Default: the trace header's, or MAP01.")
    ] = None,
    fps: Annotated[
        float | None,
        typer.Option("--fps", help="Frames per second. Default: real time (35 / --every)."),
    ] = None,
    every: Annotated[int, typer.Option("--every", help="Keep every n-th tic.")] = 1,
    resolution: Annotated[
        str, typer.Option("--resolution", help="Engine screen resolution of the replay.")
    ] = "RES_320X240",
    hud: Annotated[
        bool, typer.Option("--hud/--no-hud", help="Draw the status bar (health, shells, armor).")
    ] = True,
) -> None:
    """Render a recorded evaluation episode as a video with a step/score/action overlay."""
    from qdcli.analysis import video

    out = out or demo.with_suffix(".mp4")
    video.require_video_extra(out)  # before anything else: one line if the extra is missing
    if not demo.is_file():
        raise QdError(f"{demo}: demo not found")
    if trace is None:
        guess = default_trace_path(demo)
        trace = guess if guess.is_file() else None
        if trace is None and wad is None:
            raise QdError(f"{demo}: no trace at {guess} to name the map; pass --trace or --wad")
    elif not trace.is_file():
        raise QdError(f"{trace}: trace not found")
    res = video.render_video(
        demo,
        out,
        wad=wad,
        lump=lump,
        trace=trace,
        fps=fps,
        every=every,
        resolution=resolution,
        hud=hud,
    )
    note = "" if trace is not None else " (no trace: tic overlay only)"
    typer.echo(f"wrote {res.out} ({res.frames} frames of {res.tics} tics){note}")
    typer.echo(f"wrote {res.frames_csv}")


def register(app: typer.Typer) -> None:
    """Add `qd replay` to the root app."""
    app.command("replay")(replay)
