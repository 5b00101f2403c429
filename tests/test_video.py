"""Demo replay and videos (qdcli.video, `qd replay`) on a real recorded episode.

One short episode (~100 steps of frameskip 3, about 310 tics) is recorded once per
module with the real engine; the tests replay and render it.
"""

from __future__ import annotations

import sys

import imageio.v2 as iio
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from qdcli.analysis.video import (
    VIDEO_EXTRA_MSG,
    Overlay,
    overlay_lines,
    render_video,
    replay,
    replay_frames,
    row_at,
)
from qdcli.cli.app import _QdGroup
from qdcli.cli.video import register
from qdcli.config import BUTTONS
from qdcli.errors import QdError
from qdcli.run.loop.trace import TraceRow, default_trace_path, read_trace, write_trace
from qdcli.world.engine import create_game
from qdcli.world.map_build import MAP_SOURCES_DIR

WAD = MAP_SOURCES_DIR / "shooting_practice.wad"
FRAMESKIP = 3
STEPS = 100
# A scripted walk: turn, advance, shoot now and then.
SCRIPT = ["TURN_LEFT"] * 5 + ["MOVE_FORWARD"] * 10 + ["ATTACK"] + ["TURN_RIGHT"] * 4
TOP = {"MOVE_FORWARD": "exploration", "ATTACK": "shooting", "TURN_LEFT": "", "TURN_RIGHT": "ammo"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """(demo, trace, rows) of one recorded episode, in the `qd evaluate --record` layout."""
    folder = tmp_path_factory.mktemp("record")
    demo = folder / "seed0-ep0.lmp"
    game = create_game(WAD, seed=7)
    rows = []
    try:
        game.new_episode(str(demo))
        for step in range(STEPS):
            name = SCRIPT[step % len(SCRIPT)]
            game.make_action([int(b == name) for b in BUTTONS], FRAMESKIP)
            tic = game.get_episode_time()
            rows.append((step, tic, BUTTONS.index(name), name, TOP[name], game.get_total_reward()))
            if game.is_episode_finished():
                break
    finally:
        game.close()
    trace = folder / "seed0-ep0.trace.csv"
    lines = [f"# map=shooting_practice wad={WAD.resolve()} lump=MAP01 frameskip=3 seed=7"]
    lines.append("step,tic,action,action_name,top_module,score")
    lines += [",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in r) for r in rows]
    trace.write_text("\n".join(lines) + "\n")
    return demo, trace, rows


def _app() -> typer.Typer:
    app = typer.Typer(cls=_QdGroup, add_completion=False, pretty_exceptions_enable=False)

    @app.callback()
    def _root() -> None:  # a callback keeps a one-command app a group (so _QdGroup runs)
        pass

    register(app)
    return app


def _cli(*args):
    return CliRunner().invoke(_app(), ["replay", *map(str, args)])


# -- traces (no engine) ------------------------------------------------------------------


def test_read_trace_header_with_blanks_in_the_wad_path_and_rows(tmp_path):
    path = tmp_path / "t.trace.csv"
    path.write_text(
        "# map=health_gathering wad=/my maps/h g.wad lump=MAP01 frameskip=3 seed=42\n"
        "step,tic,action,action_name,top_module,score\n"
        "0,13,5,MOVE_FORWARD,health,0\n"
        "1,16,0,ATTACK,,1.5\n"
    )
    meta, rows = read_trace(path)
    assert meta == {
        "map": "health_gathering",
        "wad": "/my maps/h g.wad",
        "lump": "MAP01",
        "frameskip": "3",
        "seed": "42",
    }
    assert rows == [
        TraceRow(0, 13, 5, "MOVE_FORWARD", "health", 0.0),
        TraceRow(1, 16, 0, "ATTACK", "", 1.5),
    ]
    copy = tmp_path / "copy.trace.csv"
    write_trace(copy, meta, rows)
    assert read_trace(copy) == (meta, rows)


def test_bad_traces_are_one_line_errors(tmp_path):
    with pytest.raises(QdError, match="trace not found"):
        read_trace(tmp_path / "none.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("step,tic\n0,13\n")
    with pytest.raises(QdError, match="lacks columns action, action_name, top_module, score"):
        read_trace(bad)
    bad.write_text("step,tic,action,action_name,top_module,score\n0,x,5,F,,0\n")
    with pytest.raises(QdError, match=r"bad.csv:2: bad trace row"):
        read_trace(bad)


def test_row_at_covers_each_steps_tics():
    rows = [TraceRow(i, 13 + 3 * i, 0, "ATTACK", "", 0.0) for i in range(3)]  # tics 13,16,19
    got = [row_at(t, rows, 3) for t in range(8, 22)]
    #       8   9  10  11 12 13 14 15 16 17 18 19 20 21
    assert got == [-1, -1, -1, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2]
    assert row_at(5, [], 3) == -1


def test_default_trace_path(tmp_path):
    assert default_trace_path(tmp_path / "seed1-ep2.lmp") == tmp_path / "seed1-ep2.trace.csv"


def test_overlay_only_touches_its_box():
    frame = np.full((240, 320, 3), 128, np.uint8)
    lines = overlay_lines(50, TraceRow(12, 50, 5, "MOVE_FORWARD", "health", 3.0))
    assert lines == ("step 12 | tic 50 | score 3", "MOVE_FORWARD  (top: health)")
    drawn = Overlay(240).draw(frame, lines)
    changed = np.argwhere((drawn != frame).any(axis=2))
    assert len(changed) > 500  # text and dimmed box
    assert changed[:, 0].max() < 40 and changed[:, 1].max() < 200  # top-left corner only
    assert drawn.max() >= 250  # white text on the dimmed box


def test_missing_video_extra_is_one_line(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import now raises ImportError
    result = _cli(tmp_path / "x.lmp", "--out", tmp_path / "x.mp4")
    assert result.exit_code == 2
    assert result.output.strip() == f"qd: error: {VIDEO_EXTRA_MSG}"


# -- the real engine -----------------------------------------------------------------------


@pytest.mark.engine
def test_replay_is_deterministic_and_covers_the_recording(recorded):
    demo, _, rows = recorded
    first = list(replay(demo, WAD))
    again = list(replay_frames(demo, WAD))
    assert len(first) == len(again)
    assert all(np.array_equal(f, g) for (_, f), g in zip(first, again, strict=True))
    tics = [t for t, _ in first]
    assert tics == list(range(1, len(tics) + 1))  # one frame per tic, from tic 1
    assert abs(tics[-1] - rows[-1][1]) <= 1  # as long as the recording
    assert first[0][1].shape == (240, 320, 3) and first[0][1].dtype == np.uint8


@pytest.mark.engine
def test_render_mp4_with_trace_overlay(recorded, tmp_path):
    demo, trace, rows = recorded
    raw = list(replay(demo, WAD))
    out = tmp_path / "video" / "ep.mp4"
    res = render_video(demo, out, trace=trace)  # wad and lump from the trace header
    assert res.out == out and out.is_file()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp left
    video = iio.mimread(out, memtest=False)
    assert abs(len(video) - len(raw)) <= 1 and res.tics == len(raw)
    assert video[0].shape == (240, 320, 3)
    k = len(raw) // 2
    box, rest = (slice(0, 30), slice(0, 150)), (slice(60, 180), slice(0, 320))
    diff = np.abs(video[k].astype(int) - raw[k][1].astype(int))
    assert diff[box].mean() > 40  # the overlay is there (box dimmed to 3/8, white text)
    assert diff[rest].mean() < 15  # elsewhere only compression noise (H.264, yuv420p)
    frames = res.frames_csv.read_text().splitlines()
    assert frames[0] == "frame,tic,step,action,action_name,top_module,score"
    assert len(frames) == 1 + res.frames
    tic, step = rows[40][1], rows[40][0]
    assert any(ln.startswith(f"{tic - 1},{tic},{step},") for ln in frames)


@pytest.mark.engine
def test_cli_replay_defaults_and_gif(recorded, tmp_path):
    demo, _, _ = recorded
    out = tmp_path / "ep.gif"
    result = _cli(demo, "--out", out, "--every", "10", "--resolution", "RES_160X120")
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output
    gif = iio.mimread(out, memtest=False)
    assert gif[0].shape[:2] == (120, 160) and abs(len(gif) - 32) <= 1


@pytest.mark.engine
def test_cli_replay_errors_are_one_line(recorded, tmp_path):
    demo, trace, _ = recorded
    cases = [
        ((tmp_path / "none.lmp", "--out", tmp_path / "a.mp4"), "demo not found"),
        ((demo, "--out", tmp_path / "b.mp4", "--wad", tmp_path / "no.wad"), "map WAD not found"),
        ((demo, "--out", tmp_path / "c.mp4", "--trace", tmp_path / "no.csv"), "trace not found"),
    ]
    garbage = tmp_path / "garbage.lmp"
    garbage.write_bytes(b"\x00garbage" * 100)
    cases.append(((garbage, "--out", tmp_path / "d.mp4", "--trace", trace), "not a replayable"))
    empty = tmp_path / "empty.lmp"
    empty.write_bytes(b"")
    cases.append(((empty, "--out", tmp_path / "e.mp4", "--wad", WAD), "not a replayable"))
    no_trace = tmp_path / "lonely.lmp"
    no_trace.write_bytes(demo.read_bytes())
    cases.append(((no_trace,), "pass --trace or --wad"))
    for args, message in cases:
        result = _cli(*args)
        assert result.exit_code == 2, (args, result.output)
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("qd: error: "), result.output
        assert message in lines[0], lines[0]
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".mp4" or p.name.startswith(".")]
