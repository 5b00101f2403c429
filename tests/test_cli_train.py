"""The training commands' shared options, the plan printed before a run, --dry-run,
--set, evaluate's default weights, resume checks and the live display."""

from __future__ import annotations

import io
import re
import time
from pathlib import Path

import pytest
import tomli_w
from rich.console import Console
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.cli.display import RunDisplay
from qdcli.cli.options import OPTIONS, TRAINING, Options, resume_command
from qdcli.config import load_config, parse_set
from qdcli.errors import QdError
from qdcli.run.bench import speed
from qdcli.run.folder.run_toml import RunToml, stored_form
from qdcli.run.loop.progress import Progress
from qdcli.run.planning.evaluate_plan import pretrained_only_weights
from qdcli.run.planning.plan import plan_training
from qdcli.run.planning.run_dir import run_difference

runner = CliRunner()
PLAN = ("--config", "quick", "--seeds", "4", "--steps", "1000", "--eval-every", "500")
PLAN += ("--eval-episodes", "2", "--workers", "2", "--dry-run")


def qd(*args) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


@pytest.fixture
def measured(tmp_path, monkeypatch):
    """A speed cache in tmp_path, and a measurement of exactly 1000 steps/s (no engine),
    taken on an idle machine (the suite itself keeps the load average up)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(speed.os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    calls = []

    def fake(cfg):
        calls.append(cfg.game.resolution)
        return 1000.0

    monkeypatch.setattr(speed, "measure", fake)
    return calls


def test_a_measurement_on_a_busy_machine_is_taken_again_once_it_is_idle(
    tmp_path, measured, monkeypatch
):
    cfg = load_config("quick")
    monkeypatch.setattr(speed.os, "getloadavg", lambda: (9.0, 9.0, 9.0))
    busy = speed.training_speed(cfg)
    assert busy.steps_per_s == 1000.0 and "on a busy machine (load 9.0" in busy.basis
    assert "busy machine" in speed.training_speed(cfg).basis  # still busy: the cache
    assert measured == ["RES_160X120"]
    monkeypatch.setattr(speed.os, "getloadavg", lambda: (0.2, 0.2, 0.2))
    idle = speed.training_speed(cfg)  # idle now: measured again, and cached as idle
    assert measured == ["RES_160X120"] * 2 and "measured now" in idle.basis
    assert "measured on this machine" in speed.training_speed(cfg).basis


def test_the_plan_is_printed_with_the_estimate_and_nothing_is_written(tmp_path, measured):
    res = tmp_path / "res"
    code, out = qd("pretrain", "--module", "shooting", *PLAN, "--results", res)
    assert code == 0, out
    # 1000 steps + 3 evaluations (0, 500, 1000) x 2 episodes x 500 steps = 4000 steps per
    # seed, 4 s at 1000 steps/s, and a wave's start (6 s); 4 seeds on 2 workers: two
    # waves, 20 s.
    row = re.search(
        r"│ (pretrain-shooting-\S+) +│ pretrain │ +4 │ +1,000 │ +6 │ new +│ (\S+) │", out
    )
    assert row and row.group(2) == "0:00:20", out
    cache = tmp_path / "cache" / "qd" / "speed.json"
    assert "estimated 0:00:20: backend local, 2 parallel seeds" in out
    assert "1,000 steps/s per worker (measured now (2000 steps on deathmatch_practice), " in out
    assert f"cached in {cache})" in out
    assert "note: evaluation (about 12,000 steps) costs more than the training itself " in out
    assert out.endswith("dry run: nothing written\n")
    assert not res.exists() and measured == ["RES_160X120"]

    code, out = qd("train", *PLAN, "--results", res, "--eval-episodes", "0")
    assert code == 0, out
    assert measured == ["RES_160X120"]  # the cached measurement, not a new one
    assert "(measured on this machine " in out and f"cached in {cache})" in out
    assert re.search(r"│ train-\S+ +│ train +│ +4 │ +1,000 │ +0 │ new +│ 0:00:14 │", out), out
    assert "note:" not in out  # no evaluation: nothing to warn about
    assert not res.exists()


def test_every_training_and_experiment_command_has_the_shared_options():
    def flags(*cmd):
        code, out = qd(*cmd, "-h")
        assert code == 0, out
        return set(re.findall(r"(--[a-z-]+)", out))

    # typer keeps an Annotated option's first name in .default
    names = {o: OPTIONS[o].type.__metadata__[0].default for o in TRAINING}
    for cmd in ("pretrain", "train", "rotate", "finetune"):
        assert set(names.values()) <= flags(cmd), cmd
    evaluate = flags("evaluate")
    assert {"--dry-run", "--set", "--resume", "--config", "--results"} <= evaluate
    assert "--steps" not in evaluate and "--eval-every" not in evaluate
    run = flags("experiment", "run")
    assert {"--dry-run", "--set", "--steps", "--eval-episodes", "--resume", "--measure"} <= run
    assert {"--set", "--steps", "--results"} <= flags("experiment", "status")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["train", "--steps", "0"],
            "--steps: must be >= 1, got 0; 0 would train nothing; `qd evaluate` plays weights",
        ),
        (["train", "--eval-episodes", "-1"], "--eval-episodes: must be >= 0, got -1"),
        (["rotate", "--set", "agent.gamma=1.5"], "--set: agent.gamma: must be <= 1, got 1.5"),
        (["train", "--set", "agent.gama=0.5"], "--set: agent.gama: unknown key (did you mean"),
        (["train", "--set", "gamma"], "--set 'gamma': expected KEY=VALUE"),
        (["experiment", "run", "quick", "--steps", "0"], "--steps: must be >= 1, got 0"),
        (["experiment", "run", "quick", "--set", "seeds=0"], "--set: seeds: must be >= 1"),
    ],
)
def test_bad_budgets_and_sets_are_one_line(tmp_path, measured, args, message):
    code, out = qd(*args, "--results", tmp_path / "res", "--dry-run")
    assert code == 2, out
    assert out.startswith("qd: error: ") and message in out, out
    assert len(out.strip().splitlines()) == 1
    assert not (tmp_path / "res").exists()


def test_set_values_are_toml_and_apply_before_the_budget_flags():
    assert parse_set(["agent.gamma=0.95", "game.resolution=RES_320X240", "a.b=[1, 2]"]) == {
        "agent.gamma": 0.95,
        "game.resolution": "RES_320X240",
        "a.b": [1, 2],
    }
    assert parse_set(['x.y="quoted"', "x.z=true", "x.n=3e5"]) == {
        "x.y": "quoted",
        "x.z": True,
        "x.n": 300000.0,
    }
    assert parse_set(["maps.validation.wad=my.wad"]) == {
        "maps.validation.wad": str(Path("my.wad").resolve())  # relative to where qd runs
    }
    cfg = Options(config="quick", sets=["methods.train.steps=4000", "agent.gamma=0.9"]).config_for(
        "train"
    )
    assert cfg.agent.gamma == 0.9 and cfg.methods["train"].steps == 4000
    quick = load_config("quick").methods["train"]
    assert cfg.methods["train"].epsilon.steps == round(quick.epsilon.steps * 4000 / quick.steps)
    flag_wins = Options(config="quick", sets=["methods.train.steps=4000"], steps=99)
    assert flag_wins.config_for("train").methods["train"].steps == 99


def test_evaluate_without_weights_and_without_a_pretrain_run_is_one_line(tmp_path, measured):
    code, out = qd("evaluate", "--config", "quick", "--results", tmp_path)
    assert code == 2
    assert out == (
        f"qd: error: --weights: not given, and {tmp_path} holds no complete pretrain run to "
        "evaluate (run qd pretrain first, or give --weights RUN|FILE)\n"
    )
    assert list(tmp_path.iterdir()) == []  # nothing measured, nothing written


FIVE = ["ammo", "health", "armor", "shooting", "exploration"]


def _fake_run(folder, method, seeds, finished, started, modules=FIVE):
    folder.mkdir(parents=True)
    run = {"method": method, "seeds": seeds, "started": started, "modules": modules}
    (folder / "run.toml").write_text(tomli_w.dumps({"run": run}))
    for s in finished:
        (folder / f"seed={s}").mkdir()
        (folder / f"seed={s}" / "weights.npz").write_bytes(b"")


def test_the_newest_complete_pretrain_run_of_every_module_is_found(tmp_path):
    cfg = load_config("quick")
    with pytest.raises(QdError, match="holds no complete pretrain run"):
        pretrained_only_weights(cfg, tmp_path)
    _fake_run(tmp_path / "old", "pretrain", [0, 1], [0, 1], "2026-01-01T10:00:00+0000")
    _fake_run(tmp_path / "partial", "pretrain", [0, 1], [0], "2026-01-03T10:00:00+0000")
    _fake_run(tmp_path / "train", "train", [0], [0], "2026-01-04T10:00:00+0000")
    _fake_run(tmp_path / "one", "pretrain", [0], [0], "2026-01-05T10:00:00+0000", ["shooting"])
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "run.toml").write_text("not [toml")
    assert pretrained_only_weights(cfg, tmp_path)[0] == tmp_path / "old"
    _fake_run(tmp_path / "grid" / "pretrain", "pretrain", [0], [0], "2026-01-02T10:00:00+0000")
    run, line = pretrained_only_weights(cfg, tmp_path)
    assert run == tmp_path / "grid" / "pretrain" and "newest complete pretrain run" in line


def test_a_pretrain_run_of_one_module_is_not_the_pretrained_only_agent(tmp_path):
    cfg = load_config("quick")
    _fake_run(tmp_path / "one", "pretrain", [0], [0], "2026-01-05T10:00:00+0000", ["shooting"])
    lacks = r"lacks modules \['ammo', 'health', 'armor', 'exploration'\]"
    with pytest.raises(QdError, match=lacks):
        pretrained_only_weights(cfg, tmp_path)


def test_resume_command_replaces_resume_name_and_results():
    argv = ["qd", "train", "--steps", "9", "--name=x", "--results", "r", "--dry-run", "--resume"]
    assert resume_command(argv, name="t-1", results=Path("out")) == (
        "qd train --steps 9 --resume --name t-1 --results out"
    )
    argv = ["qd", "experiment", "run", "quick", "--results", "my results"]
    assert resume_command(argv, name=None, results=Path("my results")) == (
        "qd experiment run quick --resume --results 'my results'"
    )


def test_a_resumed_run_must_be_the_same_run(tmp_path):
    cfg = load_config("quick")
    plan = plan_training(cfg, "pretrain", tmp_path / "p", (0, 1), modules=("shooting",))
    run = {"method": "pretrain", "seeds": [0, 1], "modules": ["shooting"]}

    def stored(run: dict, config: dict) -> RunToml:
        return RunToml(tmp_path / "p" / "run.toml", run, None, config)

    assert run_difference(stored(run, stored_form(cfg)), plan) is None
    other = stored({**run, "modules": ["ammo"]}, stored_form(cfg))
    assert run_difference(other, plan) == "modules (run: ['ammo'], now: ['shooting'])"
    fewer = stored({**run, "seeds": [0]}, stored_form(cfg))
    assert run_difference(fewer, plan) == "seeds (run: [0], now: [0, 1])"
    changed = tomli_w_roundtrip(stored_form(cfg))
    changed["methods"]["pretrain"]["steps"] = 5
    assert run_difference(stored(run, changed), plan) == (
        "config methods.pretrain.steps (run: 5, now: 20000)"
    )


def tomli_w_roundtrip(data: dict) -> dict:
    import tomllib

    return tomllib.loads(tomli_w.dumps(data))


def _render(display: RunDisplay, width: int = 80) -> str:
    out = io.StringIO()
    Console(file=out, width=width).print(display._table())
    return out.getvalue()


def _row(text: str, first: str) -> list[str]:
    line = next(line for line in text.splitlines() if line.split()[:1] == [first])
    return line.split()


def test_the_display_shows_the_first_evaluation_and_no_false_eta():
    d = RunDisplay("run", [0, 1], 2000, plain=True)
    d(Progress(0, "train", 0, 1000, 0, note="eval 0/5"))
    text = _render(d)
    assert _row(text, "0") == ["0", "train", "eval", "0/5"] and "0:00:00" not in text
    assert _row(text, "1") == ["1", "waiting"]
    d(Progress(1, "train", 0, 1000, 0, last_eval=12.5))  # its first report: the eval result
    assert "12.5" in _render(d)
    d.rows[0].t0 = time.monotonic() - 10  # 500 steps in 10 s: 50 steps/s, 10 s to go
    d(Progress(0, "train", 500, 1000, 3))
    assert _row(_render(d), "0") == ["0", "train", "500/1,000", "50", "0:00:10"]

    e = RunDisplay("ev", [0], 10, plain=True, unit="episodes")
    e(Progress(0, "evaluate", 0, 10, 0))
    text = _render(e)
    assert "ep/s" in text and "0/10" in text and "steps" not in text


def test_the_eta_counts_the_evaluations_left_and_all_is_the_sum_of_the_seeds():
    # 1000 steps and 4 evaluation episodes (of 100 steps each in the estimate) per seed.
    d = RunDisplay("run", [0, 1, 2], 3000, plain=True, eval_cost=100)
    for seed in (0, 1):
        d(Progress(seed, "train", 0, 1000, 0, note="eval 0/2", eval_total=4))
        d.rows[seed].t0 = time.monotonic() - 10
        # 10 s: 2 episodes (200) + 300 steps = 500 units; 900 left: 18 s at 50 units/s
        d(Progress(seed, "train", 300, 1000, 2, eval_done=2, eval_total=4))
    text = _render(d)
    assert _row(text, "0")[3:5] == ["30", "0:00:18"]
    # all: 60 steps/s (30 + 30); left: 900 + 900 + a waiting seed's 1400 at 100 units/s
    assert _row(text, "all")[1:4] == ["600/3,000", "60", "0:00:32"]
    d(Progress(0, "train", 1000, 1000, 5, done=True, eval_done=4, eval_total=4))
    assert _row(_render(d), "0")[1:3] == ["done", "1,000"]


def test_the_live_table_fits_80_columns_and_keeps_its_width():
    d = RunDisplay("a-long-grid/finetune_rotate-run", [0], 1_500_000, plain=True)
    widths = set()
    for phase, note in (("health", ""), ("finetune_rotate", "eval 49/50"), ("exploration", "")):
        d(Progress(0, phase, 1_234_567, 1_500_000, 12_345, 1234.5, -1234.5, note=note))
        text = _render(d)
        lines = [line for line in text.splitlines() if line.strip()]
        assert all(len(line) <= 80 for line in lines), text
        assert ("eval 49/50" if note else "1.23M/1.50M") in text
        assert "1234.5" in text and "-1234.5" in text and f" {phase} " in text
        widths.add(max(len(line.rstrip()) for line in lines[1:]))
    assert len(widths) == 1  # a phase's name does not move the columns


def test_options_are_declared_once():
    assert set(TRAINING) == set(OPTIONS)
    for name, declared in OPTIONS.items():
        assert declared.type.__metadata__[0].help, name
    with pytest.raises(QdError, match="--workers: must be >= 1, got 0"):
        Options(workers=0).check()


TINY = ("--config", "quick", "--seeds", "1", "--steps", "300", "--eval-every", "0")
TINY += ("--eval-episodes", "1", "--workers", "1")


@pytest.mark.engine
def test_evaluate_defaults_to_the_newest_pretrain_run_and_setups_that_fail_leave_nothing(
    tmp_path, measured
):
    res = tmp_path / "res"
    code, out = qd("pretrain", "--module", "shooting", *TINY, "--results", res, "--name", "pre")
    assert code == 0, out
    before = {p: p.read_bytes() for p in res.rglob("*") if p.is_file()}

    # The design card's `qd evaluate --map validation`: no --weights needed.
    code, out = qd("evaluate", "--map", "validation", "--config", "quick", "--episodes", "2")
    assert code == 2 and "results holds no complete pretrain run" in out  # (cwd has none)
    # A pretrain run of one module is not the pretrained-only agent: the line says so.
    code, out = qd(
        "evaluate", "--map", "validation", "--config", "quick", "--episodes", "2",
        "--results", res, "--name", "ev", "--workers", "1",
    )  # fmt: skip
    assert code == 2 and len(out.strip().splitlines()) == 1
    assert f"the newest pretrain run in {res} ({res / 'pre'}) lacks modules" in out
    code, out = qd(
        "evaluate", "--map", "validation", "--config", "quick", "--episodes", "2",
        "--results", res, "--name", "ev", "--workers", "1", "--weights", res / "pre",
    )  # fmt: skip
    assert code == 0, out
    assert "│ ev  │ evaluate │     1 │          0 │             2 │ new   │" in out
    assert f"{res / 'ev'}: validation, 2 episodes x 1 seeds: mean score" in out

    # Resuming with another module is another run: refused, naming what differs.
    code, out = qd("pretrain", "--module", "ammo", *TINY, "--results", res, "--name", "pre",
                   "--resume")  # fmt: skip
    assert code == 2 and len(out.strip().splitlines()) == 1
    assert "cannot resume with other options: modules (run: ['shooting'], now: ['ammo'])" in out
    assert "; it was started as: qd" in out  # (run.toml's command: here pytest's argv, maybe empty)
    # Finetuning needs every module: refused before a run folder exists.
    code, out = qd("finetune", "--from", res / "pre", *TINY, "--results", res, "--name", "ft")
    assert code == 2 and len(out.strip().splitlines()) == 1
    assert "no weights for module 'ammo' (it has shooting)" in out
    # A map whose WAD is missing: refused before a run folder exists.
    code, out = qd(
        "evaluate", "--weights", res / "pre", "--config", "quick", "--episodes", "1",
        "--results", res, "--name", "nowad", "--set", f"maps.validation.wad={tmp_path / 'no.wad'}",
    )  # fmt: skip
    assert code == 2 and out == f"qd: error: map 'validation': no such WAD {tmp_path / 'no.wad'}\n"
    assert sorted(p.name for p in res.iterdir()) == ["ev", "pre"]
    assert {p: p.read_bytes() for p in (res / "pre").rglob("*") if p.is_file()} == {
        p: b for p, b in before.items() if p.is_relative_to(res / "pre")
    }
