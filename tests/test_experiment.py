"""`qd experiment`: grid parsing and validation, a tiny grid end to end, skip, resume, status."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from thesis_names import MODULE_NAMES
from typer.testing import CliRunner

from qdcli.agent.weights import load_weights
from qdcli.cli.app import app
from qdcli.cli.experiment import register
from qdcli.config import dump_config, load_config
from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from qdcli.run.folder.run_toml import read_run_toml
from qdcli.run.planning.grid import Overrides, grid_status, plan_grid

REPO = Path(__file__).resolve().parent.parent
QUICK = REPO / "experiments" / "quick.toml"
THESIS = REPO / "experiments" / "thesis.toml"
runner = CliRunner()

if not any(g.name == "experiment" for g in app.registered_groups):
    register(app)  # until qdcli/cli.py registers it itself


def qd(*args) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


SHAPE = [
    ("pretrain", "pretrain", None),
    ("train", "train", None),
    ("rotate", "rotate", None),
    ("finetune", "finetune", "pretrain"),
    ("finetune_rotate", "finetune_rotate", "pretrain"),
    ("pretrained_only", "evaluate", "pretrain"),
]


@pytest.mark.parametrize(("path", "name", "seeds"), [(THESIS, "thesis", 20), (QUICK, "quick", 2)])
def test_the_shipped_grids_have_the_thesis_shape(path, name, seeds, tmp_path):
    exp = load_config(path).experiment
    assert exp.name == name
    assert [(r.name, r.method, r.from_run or r.weights) for r in exp.runs] == SHAPE
    assert {r.seeds for r in exp.runs} == {seeds}
    grid = plan_grid(path, tmp_path)
    assert grid.root == tmp_path / name
    assert [r.run_dir.name for r in grid.runs] == [n for n, _, _ in SHAPE]


def test_the_quick_grid_plans_the_quick_budgets(tmp_path):
    runs = {r.name: r for r in plan_grid(QUICK, tmp_path).runs}
    assert runs["pretrain"].steps_per_seed == 5 * 20_000
    assert runs["train"].steps_per_seed == runs["rotate"].steps_per_seed == 20_000
    assert runs["finetune"].steps_per_seed == 20_000
    # Evaluations at 0, 5000, 10000, 15000 and the end (20000) per module, 5 episodes each.
    assert runs["pretrain"].eval_episodes_per_seed == 5 * 5 * 5
    assert runs["train"].eval_episodes_per_seed == 5 * 5
    assert runs["pretrained_only"].episodes == 10 and runs["pretrained_only"].map == "validation"
    assert runs["train"].config.seeds == 2
    # --steps overrides every training run; pretrain counts it per module.
    small = {r.name: r for r in plan_grid(QUICK, tmp_path, Overrides(steps=100)).runs}
    assert small["pretrain"].steps_per_seed == 500 and small["finetune"].steps_per_seed == 100


def _grid_file(tmp_path: Path, runs: str, name: str = "g") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'base = "{QUICK}"\n[experiment]\nname = "{name}"\n{runs}')
    return path


PRETRAIN = '[[experiment.runs]]\nname = "pre"\nmethod = "pretrain"\n'


@pytest.mark.parametrize(
    ("runs", "message"),
    [
        (
            '[[experiment.runs]]\nname = "x"\nmethod = "finetuning"\n',
            "experiment.runs[0].method: unknown method 'finetuning' (known: pretrain, train, "
            "rotate, finetune, finetune_rotate, finetune_modules, evaluate)",
        ),
        (
            '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\n',
            "experiment.runs[0].from: missing: a finetune run starts from the grid's pretrain run",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\nfrom = "pree"\n',
            "experiment.runs[1].from: no run named 'pree' in the grid (runs: pre, ft)",
        ),
        (
            '[[experiment.runs]]\nname = "t"\nmethod = "train"\n'
            '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\nfrom = "t"\n',
            "experiment.runs[1].from: 't' is a train run; finetuning starts from a pretrain run",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "e"\nmethod = "evaluate"\n',
            "experiment.runs[1].weights: missing: an evaluate run names the grid run",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "e"\nmethod = "evaluate"\n'
            'weights = "pre"\nsteps = 10\n',
            "experiment.runs[1].steps: does not apply to method 'evaluate'",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "pre"\nmethod = "train"\n',
            "experiment.runs[1].name: 'pre' is listed twice",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\n'
            'from = "pre"\nseeds = 3\n',
            "experiment.runs[1].seeds: 3 seeds, but 'pre' has only 2",
        ),
        ("runs = []\n", "experiment.runs: must list at least one run"),
        # A run's `set`: every key and value checked as the file's own would be.
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\n'
            'set = { "agent.gama" = 0.9 }\n',
            "experiment.runs[1] (t) set: agent.gama: unknown key (did you mean 'gamma'?)",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\n'
            'set = { "agent.gamma" = 2.0 }\n',
            "experiment.runs[1] (t) set: agent.gamma: must be <= 1, got 2",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\n'
            'set = { agent = { normalize_alpha = "no" } }\n',
            "experiment.runs[1] (t) set: agent.normalize_alpha: must be true or false, got 'no'",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\n'
            'set = { "evaluation.epsilon.start" = 0.1 }\n',
            "experiment.runs[1] (t) set: evaluation.epsilon: is a value, not a table",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\nset = { seeds = 3 }\n',
            "experiment.runs[1] (t) set: seeds: cannot be set per run (use the run's own `seeds`",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\nset = 0.5\n',
            "experiment.runs[1].set: must be a table, got 0.5",
        ),
        (
            '[[experiment.runs]]\nname = "pre"\nmethod = "pretrain"\nmodules = ["health"]\n'
            '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\nfrom = "pre"\n'
            'modules = ["health", "ammo"]\n',
            "experiment.runs[1].from: 'pre' does not pretrain ammo, which this run needs",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "t"\nmethod = "train"\nmodules = ["hp"]\n',
            "experiment.runs[1].modules[0]: unknown module 'hp'",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "f"\nmethod = "finetune_modules"\n'
            'from = "pre"\nmap = "shooting_practice"\n',
            "experiment.runs[1].modules: missing: a finetune_modules run names the modules",
        ),
        (
            PRETRAIN + '[[experiment.runs]]\nname = "f"\nmethod = "finetune_modules"\n'
            'from = "pre"\nmodules = ["shooting"]\nmap = "shooting"\n',
            "experiment.runs[1].map: unknown map 'shooting'",
        ),
    ],
)
def test_a_bad_grid_is_one_error_line(tmp_path, runs, message):
    path = _grid_file(tmp_path, runs)
    with pytest.raises(QdError) as err:
        load_config(path)
    assert str(err.value).startswith(f"{path}: {message}")
    assert "\n" not in str(err.value)
    code, out = qd("experiment", "status", path, "--results", tmp_path)
    assert code == 2 and out.strip() == f"qd: error: {err.value}"


def test_a_runs_set_changes_only_that_run_and_names_it_in_run_toml(tmp_path):
    path = _grid_file(
        tmp_path,
        PRETRAIN + '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\nfrom = "pre"\n'
        '[[experiment.runs]]\nname = "ft_eps"\nmethod = "finetune"\nfrom = "pre"\n'
        'set = { "evaluation.epsilon" = 0.05, "agent.normalize_alpha" = false }\n'
        '[[experiment.runs]]\nname = "sh"\nmethod = "finetune_modules"\nfrom = "pre"\n'
        'modules = ["shooting"]\nmap = "health_gathering"\n'
        'set = { "methods.finetune_modules.epsilon" = { start = 0.2, end = 0.2 } }\n',
    )
    grid = plan_grid(path, tmp_path, Overrides(steps=100))
    runs = {r.name: r for r in grid.runs}
    assert runs["ft"].config.evaluation.epsilon == 0.0
    assert runs["ft"].config.agent.normalize_alpha is True
    assert runs["ft_eps"].config.evaluation.epsilon == 0.05
    assert runs["ft_eps"].config.agent.normalize_alpha is False
    assert runs["ft_eps"].config.methods == runs["ft"].config.methods  # nothing else changed
    sh = runs["sh"].config.methods["finetune_modules"]
    assert sh.maps == ("health_gathering",) and sh.steps == 100
    # The set schedule, then the command line's --steps rescales its window (100 of 100).
    assert (sh.epsilon.start, sh.epsilon.end, sh.epsilon.steps) == (0.2, 0.2, 100)


def test_a_row_of_some_modules_narrows_its_config_over_a_shared_pretraining(tmp_path):
    path = _grid_file(
        tmp_path,
        PRETRAIN + '[[experiment.runs]]\nname = "two"\nmethod = "finetune"\nfrom = "pre"\n'
        'modules = ["shooting", "health"]\n'
        '[[experiment.runs]]\nname = "two_only"\nmethod = "evaluate"\nweights = "pre"\n'
        'modules = ["health", "shooting"]\n'
        '[[experiment.runs]]\nname = "all"\nmethod = "finetune"\nfrom = "pre"\n'
        '[agent.priorities.ammo]\nvariable = "shells"\nat = [[0, 2.0], [20, 1.0]]\n',
    )
    runs = {r.name: r for r in plan_grid(path, tmp_path).runs}
    # the config's module order, whatever the row's
    assert runs["two"].config.module_names == runs["two_only"].config.module_names == (
        "health", "shooting")  # fmt: skip
    assert set(runs["two"].config.pretrain_maps) == {"health", "shooting"}
    assert runs["all"].config.module_names == runs["pre"].config.module_names
    assert len(runs["pre"].config.module_names) == 5
    # a priority of a module the row does not have goes with it
    assert runs["two"].config.agent.priorities == ()
    assert [p.module for p in runs["all"].config.agent.priorities] == ["ammo"]


def test_a_config_without_a_grid_is_refused(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text(dump_config(load_config(QUICK)))  # the resolved config has no grid
    code, out = qd("experiment", "status", path)
    assert code == 2
    assert out.strip() == (
        f"qd: error: {path}: has no [experiment] section (see experiments/thesis.toml)"
    )


# A tiny grid of the thesis's shape (rotate left out): short map timeouts so that every
# episode ends within 100 steps, a few hundred steps per run.
TINY = f"""
base = "{QUICK}"
checkpoint_every = 100
[maps.health_gathering]
timeout = 300
[maps.ammo_gathering]
timeout = 300
[maps.armor_gathering]
timeout = 300
[maps.shooting_practice]
timeout = 300
[maps.navigation_practice]
timeout = 300
[maps.deathmatch_practice]
timeout = 300
[maps.validation]
timeout = 300

[experiment]
name = "tiny"
[[experiment.runs]]
name = "pretrain"
method = "pretrain"
[[experiment.runs]]
name = "finetune"
method = "finetune"
from = "pretrain"
[[experiment.runs]]
name = "train"
method = "train"
[[experiment.runs]]
name = "pretrained_only"
method = "evaluate"
weights = "pretrain"
"""
OPTS = ("--steps", "200", "--eval-every", "0", "--eval-episodes", "1", "--episodes", "2")


def _status(path: Path, results: Path) -> dict[str, tuple[str, dict[int, str]]]:
    grid = plan_grid(path, results, Overrides(steps=200, eval_every=0, eval_episodes=1, episodes=2))
    return {st.run.name: (st.state, st.seeds) for st in grid_status(grid)}


@pytest.mark.engine
def test_a_tiny_grid_runs_end_to_end_skips_and_resumes(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    results = tmp_path / "results"
    names = ["pretrain", "train", "finetune", "pretrained_only"]  # dependency order
    assert _status(path, results) == {n: ("missing", {0: "missing", 1: "missing"}) for n in names}

    code, out = qd("experiment", "run", path, "--results", results, "--workers", "1", *OPTS)
    assert code == 0, out
    assert "estimated" in out and "2 cores available" in out
    # Pretrain first, finetune and the pretrained-only evaluation after it.
    order = [out.index(f"run {results / 'tiny' / n} complete") for n in names]
    assert order == sorted(order)
    root = results / "tiny"
    assert sorted(p.name for p in root.iterdir()) == sorted(
        [*names, "figures", "findings", "summary.csv", "summary.md"]
    )
    # The grid can test findings (train, finetune, pretrained only): qd findings ran last.
    assert (root / "findings" / "findings.md").is_file()
    assert _status(path, results) == {n: ("done", {0: "done", 1: "done"}) for n in names}
    eps = pd.read_parquet(root / "finetune" / "seed=0" / "episodes.parquet")
    assert eps.step_end.max() == 200 and (eps.steps <= 100).all()
    assert eps.epsilon.iloc[0] == pytest.approx(0.1)  # the finetune schedule's start
    evals = pd.read_parquet(root / "pretrained_only" / "seed=1" / "evals.parquet")
    assert len(evals) == 2 and set(evals["map"]) == {"validation"}
    pre = pd.read_parquet(root / "pretrain" / "seed=0" / "episodes.parquet")
    assert list(dict.fromkeys(pre.phase)) == ["ammo", "health", "armor", "shooting", "exploration"]
    summary = pd.read_csv(root / "summary.csv")
    assert {"finetune", "train", "pretrained_only"} <= set(summary["run"])
    assert list((root / "figures").glob("validation.png"))

    # A second invocation skips every complete run and changes no log.
    logs = {p: p.stat().st_mtime_ns for p in root.glob("*/seed=*/*.parquet")}
    # (--no-plot from here on: the figures are drawn, and checked, once above)
    code, out = qd("experiment", "run", path, "--results", results, "--no-plot", *OPTS)
    assert code == 0, out
    assert all(f"{n}: complete (2 seeds), skipped" in out for n in names)
    assert {p: p.stat().st_mtime_ns for p in root.glob("*/seed=*/*.parquet")} == logs

    # Make train partial: seed 1 interrupted (a checkpoint, not done), finetune's seed 1 gone.
    ckpt_path = checkpoint_path(root / "train" / "seed=1")
    save_checkpoint(ckpt_path, replace(load_checkpoint(ckpt_path), done=False))
    (root / "train" / "seed=1" / "weights.npz").unlink()
    for f in (root / "finetune" / "seed=1").iterdir():
        f.unlink()
    (root / "finetune" / "seed=1").rmdir()
    status = _status(path, results)
    assert status["train"] == ("partial", {0: "done", 1: "running"})
    assert status["finetune"] == ("partial", {0: "done", 1: "missing"})
    assert status["pretrain"][0] == "done"
    code, out = qd("experiment", "status", path, "--results", results, *OPTS)
    assert code == 0
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if cells and cells[0] in names:
            rows[cells[0]] = cells[1:7]
    # method, state, done, running, missing, steps
    assert rows["train"] == ["train", "partial", "1", "1", "0", "400/400"]
    assert rows["finetune"] == ["finetune", "partial", "1", "0", "1", "200/400"]
    assert rows["pretrain"][1:5] == ["done", "2", "0", "0"]

    code, out = qd("experiment", "run", path, "--results", results, *OPTS)
    assert code == 2
    assert "partial run (1/2 seeds finished); continue it with --resume" in out
    code, out = qd("experiment", "run", path, "--results", results, "--resume", "--no-plot",
                   *OPTS)  # fmt: skip
    assert code == 0, out
    assert _status(path, results) == {n: ("done", {0: "done", 1: "done"}) for n in names}
    again = pd.read_parquet(root / "finetune" / "seed=1" / "episodes.parquet")
    assert again.step_end.max() == 200

    # Other overrides than the runs on disk were made with: refused, nothing touched.
    code, out = qd("experiment", "run", path, "--results", results, "--steps", "300")
    assert code == 2
    assert "made with another config (or --seeds/--steps/...): methods.pretrain.steps" in out


EPSILON_STUDY = REPO / "experiments" / "epsilon_study.toml"


@pytest.mark.engine
def test_a_tiny_epsilon_study_draws_figure_17_and_freezes_the_other_modules(tmp_path):
    results = tmp_path / "results"
    code, out = qd(
        "experiment", "run", EPSILON_STUDY, "--results", results, "--workers", "1",
        "--seeds", "1", "--steps", "200", "--eval-every", "100", "--eval-episodes", "1",
        "--episodes", "2",
    )  # fmt: skip
    assert code == 0, out
    root = results / "epsilon_study"
    figures = root / "figures"
    assert (figures / "epsilon.png").is_file()
    curves = pd.read_csv(figures / "epsilon.csv")
    curves = curves[curves["kind"] == "curve"]
    assert sorted(set(curves["label"])) == ["ε = 0.05", "ε = 0.10", "ε = 0.20"]
    assert sorted(set(curves["train_step"])) == [0, 100, 200]
    for name in ("shooting_eps0.05", "shooting_eps0.10", "shooting_eps0.20"):
        assert (figures / f"weights-{name}-seed0-shooting.png").is_file()  # Figure 18(c)

    run = root / "shooting_eps0.20"
    assert read_run_toml(run).run["set"] == {
        "methods.finetune_modules.epsilon.start": 0.2,
        "methods.finetune_modules.epsilon.end": 0.2,
        "evaluation.every": 50_000,
    }
    # Shooting trains alone on shooting practice with its constant ε ...
    eps = pd.read_parquet(run / "seed=0" / "episodes.parquet")
    assert set(eps["map"]) == {"shooting_practice"} and (eps["epsilon"] == 0.2).all()
    others = [m for m in MODULE_NAMES if m != "shooting"]
    assert eps["reward_shooting"].notna().all()
    assert eps[[f"reward_{m}" for m in others]].isna().all().all()
    # ... while the others keep their pretrained weights, bit for bit (bias column too).
    pre = load_weights(root / "pretrain" / "seed=0" / "weights.npz").modules
    after = load_weights(run / "seed=0" / "weights.npz").modules
    assert list(after) == list(MODULE_NAMES)
    for m in MODULE_NAMES:
        assert np.array_equal(after[m].weights, pre[m].weights) == (m in others), m
        assert after[m].bias == pre[m].bias
    # The evaluated agent is the combined one: before finetuning it is the pretrained-only
    # agent, playing the same first validation episode step for step.
    ev = pd.read_parquet(run / "seed=0" / "evals.parquet")
    po = pd.read_parquet(root / "pretrained_only" / "seed=0" / "evals.parquet")
    assert set(ev["map"]) == {"validation"} and len(po) == 2
    cols = ["score", "kills", "steps", "end_reason"]
    assert ev[ev["eval_index"] == 0][cols].iloc[0].tolist() == po[cols].iloc[0].tolist()
    summary = pd.read_csv(root / "summary.csv")
    assert "shooting_eps0.20" in set(summary["label"])  # the row's own name
