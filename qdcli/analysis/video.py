"""Videos of recorded episodes: replay an engine demo headless, overlay the trace, encode.

`qd evaluate --record DIR` writes each evaluation episode as a demo
`seed<k>-ep<i>.lmp` plus a trace `seed<k>-ep<i>.trace.csv` (one row per learning
step, TRACE_COLUMNS, after a `# key=value ...` header naming the map). Replaying the
demo reproduces every tic (docs/engine.md "Recording"), so the video is rendered after the
fact, at any resolution, without slowing down evaluation.

Frame i of a replay is the screen after engine tic `tic`; trace row j covers the tics
(tic[j-1], tic[j]] during which step j's action was held (row 0: the `frameskip`
tics before tic[0]). The overlay shows that row: step, score, action and the module
that wanted the action most.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qdcli.atomic import publish, temp_beside, write_bytes
from qdcli.errors import QdError
from qdcli.run.loop.trace import TraceRow, read_trace
from qdcli.world.replay import replay, replay_frames  # noqa: F401 (replay_frames: API)

VIDEO_EXTRA_MSG = "qd replay needs the video extra: pip install 'qdcli[video]'"

TICRATE = 35
"""Engine tics per second: `fps=None` plays a video in real time."""


def row_at(tic: int, rows: Sequence[TraceRow], frameskip: int) -> int:
    """The index of the trace row covering engine tic `tic`, or -1 (before step 0).

    Row j covers (rows[j-1].tic, rows[j].tic]; row 0 covers the `frameskip` tics up to
    rows[0].tic. Tics after the last row (the demo's closing tic) get the last row.
    `rows` must be in tic order, as a trace is written.
    """
    if not rows or tic <= rows[0].tic - frameskip:
        return -1
    lo, hi = 0, len(rows) - 1
    while lo < hi:  # first row whose end tic >= tic
        mid = (lo + hi) // 2
        if rows[mid].tic < tic:
            lo = mid + 1
        else:
            hi = mid
    return lo


# -- overlay ---------------------------------------------------------------------------


class Overlay:
    """Draws a few lines of text in a dimmed box at the top-left of a frame.

    PIL (a matplotlib dependency, so always present) renders the text; the box is
    dimmed in NumPy. Text masks are cached per label, since a label lasts a whole step.
    """

    def __init__(self, height: int) -> None:
        from PIL import ImageFont

        self.size = max(8, round(height / 20))  # 12 px at 240 rows
        try:
            self.font = ImageFont.load_default(size=self.size)
        except (TypeError, OSError):  # old Pillow or no FreeType: the small bitmap font
            self.font = ImageFont.load_default()
        self.pad = max(2, self.size // 4)
        self._cache: dict[tuple[str, ...], np.ndarray] = {}

    def mask(self, lines: tuple[str, ...]) -> np.ndarray:
        """Alpha (h, w) uint16 in 0..256 of the text lines, including the padding."""
        got = self._cache.get(lines)
        if got is not None:
            return got
        from PIL import Image, ImageDraw

        step = self.size + self.pad
        width = max(int(self.font.getlength(s)) for s in lines) + 2 * self.pad
        img = Image.new("L", (width, step * len(lines) + self.pad), 0)
        draw = ImageDraw.Draw(img)
        for i, s in enumerate(lines):
            draw.text((self.pad, self.pad + i * step), s, fill=255, font=self.font)
        got = (np.asarray(img, dtype=np.uint16) * 257 + 255) >> 8  # 0..255 -> 0..256
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[lines] = got
        return got

    def draw(self, frame: np.ndarray, lines: tuple[str, ...]) -> np.ndarray:
        """A copy of `frame` (H, W, 3) uint8 with `lines` drawn at the top-left."""
        out = frame.copy()
        alpha = self.mask(lines)
        h, w = min(alpha.shape[0], out.shape[0]), min(alpha.shape[1], out.shape[1])
        alpha = alpha[:h, :w, None]
        # Dim the box to 3/8 so white text reads on any wall, then blend the text in.
        box = (out[:h, :w].astype(np.uint16) * 3) >> 3
        out[:h, :w] = ((box * (256 - alpha) + 255 * alpha) >> 8).astype(np.uint8)
        return out


def overlay_lines(tic: int, row: TraceRow | None) -> tuple[str, ...]:
    """The overlay text of a frame: tic only, or step/score and action <- module."""
    if row is None:
        return (f"tic {tic}",)
    who = f"  (top: {row.top_module})" if row.top_module else ""
    return (f"step {row.step} | tic {tic} | score {row.score:g}", f"{row.action_name}{who}")


# -- video -----------------------------------------------------------------------------


def require_video_extra(out: str | Path) -> None:
    """Raise QdError (VIDEO_EXTRA_MSG) unless imageio (and ffmpeg for non-GIF) import."""
    try:
        import imageio  # noqa: F401

        if Path(out).suffix.lower() != ".gif":
            import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise QdError(VIDEO_EXTRA_MSG) from None


@dataclass(frozen=True)
class VideoResult:
    out: Path  # the video
    frames_csv: Path  # per-frame sidecar: frame, tic and the trace row shown
    frames: int  # frames written
    tics: int  # tics replayed


def render_video(
    demo: str | Path,
    out: str | Path,
    *,
    wad: str | Path | None = None,
    lump: str | None = None,
    trace: str | Path | None = None,
    fps: float | None = None,
    every: int = 1,
    resolution: str = "RES_320X240",
    hud: bool = True,
) -> VideoResult:
    """Replay `demo` and write it as a video (MP4, or GIF if `out` ends in .gif).

    wad/lump default to the trace header's. every: keep every n-th tic. fps: frames per
    second, default real time (35 / every). Each frame carries an overlay (the trace
    row covering its tic, or just the tic without a trace). Alongside, `<out>.csv`
    maps each frame to its tic and trace row. Both files are written atomically
    (temp file + rename): a failed render leaves no partial video behind.
    """
    out = Path(out)
    if every < 1:
        raise QdError(f"--every: must be >= 1, got {every}")
    if fps is not None and fps <= 0:
        raise QdError(f"--fps: must be > 0, got {fps:g}")
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise QdError(f"{out}: video name must end in .mp4 or .gif")
    require_video_extra(out)
    meta, rows = read_trace(trace) if trace is not None else ({}, [])
    if wad is None:
        if "wad" not in meta:
            raise QdError(f"{demo}: no map WAD known (give a trace with a header, or a WAD)")
        wad = _resolve_wad(meta["wad"], Path(trace) if trace is not None else None)
    lump = lump or meta.get("lump") or "MAP01"
    try:
        frameskip = int(meta.get("frameskip", 1))
    except ValueError:
        raise QdError(f"{trace}: bad frameskip in header: {meta['frameskip']!r}") from None
    fps = TICRATE / every if fps is None else fps

    frames = replay(demo, wad, lump, resolution=resolution, hud=hud)
    first = next(frames, None)  # engine errors surface here, before any file is made
    if first is None:
        raise QdError(f"{demo}: the demo holds no tics")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_beside(out)
    kept: list[tuple[int, int]] = []  # (frame tic, trace row index or -1)
    overlay = Overlay(first[1].shape[0])
    n_tics = 0
    try:
        with _writer(tmp, fps) as writer:
            for tic, frame in itertools.chain([first], frames):
                n_tics += 1
                if (n_tics - 1) % every:
                    continue
                j = row_at(tic, rows, frameskip)
                lines = overlay_lines(tic, rows[j] if j >= 0 else None)
                writer.append_data(overlay.draw(frame, lines))
                kept.append((tic, j))
        publish(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    frames_csv = out.with_name(out.name + ".csv")
    write_bytes(frames_csv, _frames_csv(kept, rows).encode())
    return VideoResult(out=out, frames_csv=frames_csv, frames=len(kept), tics=n_tics)


def _frames_csv(kept: list[tuple[int, int]], rows: Sequence[TraceRow]) -> str:
    lines = ["frame,tic,step,action,action_name,top_module,score"]
    for i, (tic, j) in enumerate(kept):
        if j < 0:
            lines.append(f"{i},{tic},,,,,")
        else:
            r = rows[j]
            lines.append(
                f"{i},{tic},{r.step},{r.action},{r.action_name},{r.top_module},{r.score:g}"
            )
    return "\n".join(lines) + "\n"


@contextlib.contextmanager
def _writer(path: Path, fps: float):
    import imageio.v2 as iio

    if path.suffix.lower() == ".gif":
        # Pillow's GIF writer: duration per frame in ms (GIF stores centiseconds).
        writer = iio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    else:
        # macro_block_size=1: keep the frame size (else ffmpeg resizes to a multiple of 16).
        # H.264 preset veryfast: ~3x faster than the default at about the same size here.
        writer = iio.get_writer(
            path,
            fps=fps,
            macro_block_size=1,
            codec="libx264",
            quality=None,
            pixelformat="yuv420p",
            output_params=["-preset", "veryfast", "-crf", "23"],
            ffmpeg_log_level="error",
        )
    try:
        yield writer
    finally:
        writer.close()


def _resolve_wad(wad: str, trace: Path | None) -> Path:
    """A header's WAD path; a relative one is tried from the cwd, then the trace's folder."""
    path = Path(wad)
    if not path.is_absolute() and not path.is_file() and trace is not None:
        beside = trace.parent / path
        if beside.is_file():
            return beside
    return path
