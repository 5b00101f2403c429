"""Live curves (TensorBoard event files written while a seed runs), the latest
evaluation `qd experiment status` shows, and a resumed run that is already complete."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from tensorboardX.proto import event_pb2
from tensorboardX.record_writer import masked_crc32c
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.run.folder.live_curves import LiveCurves
from qdcli.run.folder.logs import read_run
from qdcli.run.planning.grid import latest_evaluation

runner = CliRunner()
QUICK = "experiments/quick.toml"


def read_events(folder: Path) -> list[event_pb2.Event]:
    """Every event of a folder's event files, in file order: TFRecords (length, its
    masked CRC-32C, the serialized Event, its masked CRC-32C), as TensorBoard reads them."""
    events = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            header = data[i : i + 8]
            (length,) = struct.unpack("<Q", header)
            assert struct.unpack("<I", data[i + 8 : i + 12])[0] == masked_crc32c(header)
            body = data[i + 12 : i + 12 + length]
            assert struct.unpack("<I", data[i + 12 + length : i + 16 + length])[0] == (
                masked_crc32c(body)
            )
            events.append(event_pb2.Event.FromString(body))
            i += 16 + length
    return events


def scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for event in read_events(folder):
        for value in event.summary.value:
            out.setdefault(value.tag, []).append((event.step, value.simple_value))
    return out


def test_a_resumed_seed_hides_what_it_plays_again(tmp_path):
    row = {"phase": "train", "step_end": 0, "steps": 100, "wall_s": 0.5, "score": 1.0,
           "obey_ammo": float("nan")}  # fmt: skip
    first = LiveCurves(tmp_path, {"train": 0})
    for step in (100, 200, 300):
        first.episode({**row, "step_end": step, "score": float(step)})
    first.close()
    again = LiveCurves(tmp_path, {"train": 0}, resume_step=200)
    again.episode({**row, "step_end": 300, "score": 7.0})
    again.close()
    events = read_events(tmp_path)
    starts = [e.step for e in events if e.HasField("session_log")]
    assert starts == [200]  # TensorBoard drops the first file's steps >= 200
    assert [e.file_version for e in events if e.file_version] == ["brain.Event:2"] * 2
    curves = scalars(tmp_path)
    assert curves["train/steps_per_s"][0] == (100, 200.0)
    assert curves["train/score"] == [(100, 100.0), (200, 200.0), (300, 300.0), (300, 7.0)]
    assert "train/obey_ammo" not in curves  # NaN: no point


@pytest.mark.engine
def test_a_running_seed_writes_its_curves_and_status_shows_its_latest_evaluation(tmp_path):
    args = ("train", "--config", QUICK, "--results", tmp_path, "--name", "t", "--seeds", "1",
            "--steps", "1200", "--eval-every", "600", "--eval-episodes", "2",
            "--workers", "1")  # fmt: skip
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    run = tmp_path / "t"
    curves = scalars(run / "seed=0")
    episodes = read_run(run, "episodes")
    assert curves["train/score"] == list(zip(episodes.step_end, episodes.score, strict=True))
    assert [v for _, v in curves["train/kills"]] == list(episodes.kills)
    for module in ("ammo", "health", "armor", "shooting", "exploration"):
        obey = episodes[f"obey_{module}"]  # NaN where the module was never asked: no point
        points = curves.get(f"train/obey_{module}", [])
        assert [s for s, _ in points] == list(episodes.step_end[obey.notna()])
        assert [v for _, v in points] == pytest.approx(list(obey.dropna()))  # float32
        assert len(curves[f"train/reward_{module}"]) == len(episodes)
    assert {"train/epsilon", "train/alpha", "train/steps_per_s"} <= set(curves)
    evals = read_run(run, "evals")
    means = evals.groupby("train_step")["score"].mean()
    assert [s for s, _ in curves["eval/score"]] == [0, 600, 1200]
    assert [v for _, v in curves["eval/score"]] == pytest.approx(list(means))

    assert latest_evaluation(run, [0]) == pytest.approx((means[1200], 1))
    assert latest_evaluation(run, [0, 1]) == pytest.approx((means[1200], 1))  # seed 1: none

    # Resuming a complete run says so and changes nothing.
    def files():  # run.lock names its holder: the resuming command took it
        return {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and p.name != "run.lock"}

    before = files()
    again = runner.invoke(app, [*map(str, args), "--resume"])
    assert again.exit_code == 0, again.output
    assert "is complete: every seed is done, nothing to resume" in again.output
    assert files() == before
