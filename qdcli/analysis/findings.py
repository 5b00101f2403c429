"""The thesis's findings F1-F9 (SPEC, "The thesis's findings"; thesis sections 7 and 8),
computed from a grid's runs with one decision rule.

Pipeline: run directories -> `collect` -> `FindingsData`, four small per-seed tables (the
only inputs of the statistics, and what `write_data` stores as CSV so that a report can
be recomputed from kilobytes, e.g. results/example/findings/data/) -> `compute` ->
`Finding`s, each made of `Part`s -> `render_text` (terminal), `render_markdown`,
`render_csv`, `readme_block`.

The seed is the unit: every statistic is a mean across seeds of one number per seed.
- A run's evaluation score of seed k at evaluation i is the mean over its episodes.
  start = evaluation 0 (before training), final = the run's last evaluation (seeds that
  did not reach it are left out), "after" = the mean over evaluations 1..last (each
  evaluation weighs the same). An evaluate run (pretrained only) has one level per seed:
  the mean over all its episodes.
- Within one run, or between two runs that start from the same pretrain seeds (finetune
  and finetune_rotate; the epsilon study's runs), values are paired by seed and the
  interval is Student's t on the per-seed differences. Between independent runs (train vs
  rotate, ...) it is Welch's t on the difference of means, reported with P(X > Y) and its
  Newcombe interval (qdcli.analysis.stats).
- A drop (F4, F5) is the mean of the evaluations after the start minus the start, paired
  by seed: not each seed's lowest point (a minimum over noisy evaluations is below the
  start even when nothing changes).

Decision rule (RULE): per part, reproduced when the 95% CI lies entirely on the thesis's
side of the part's threshold, contradicted when entirely on the other side, otherwise
inconclusive. A finding is reproduced when every counted part is, contradicted when any
counted part is, otherwise inconclusive; "not tested" when none of its runs are there.

Power: for each part, the seeds per run with which a t interval would lie on the thesis's
side with 80% chance (`stats.seeds_needed`), given this grid's per-seed spread and an
effect size: the thesis's where it states one in our units (F4: down to train's final
level; F8: 10%; F9: at the maximum), else the effect measured here (marked "measured").
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from qdcli.analysis import stats
from qdcli.analysis.run_data import load_run
from qdcli.atomic import write_bytes
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, read_run, run_files
from qdcli.run.folder.run_toml import has_run_toml, read_run_toml

RULE = (
    "**reproduced** when the 95% CI across seeds of the finding's statistic lies entirely "
    "on the thesis's side, **contradicted** when it lies entirely on the other side, "
    "otherwise **inconclusive**"
)
COMBINE = (
    "a finding with several parts is reproduced when every part is, contradicted when "
    "any part is, otherwise inconclusive; parts marked (info) do not count"
)
INTERVALS = (
    "95% intervals across seeds: Student's t for a mean of per-seed values (paired by "
    "seed within a run, and between runs that start from the same pretrained seeds), "
    "Welch's t for a difference between independent runs, Newcombe's score interval "
    "(method 5) for P(X > Y)"
)
CONFIDENCE = 0.95
POWER = 0.8
FEW_SEEDS = 5  # rows resting on fewer seeds than this are flagged

# The canonical run of each role: the grid's run of that method, or, if it has several,
# the one with this name (experiments/thesis.toml and medium.toml name them so).
ROLES = {
    "train": "train",
    "rotate": "rotate",
    "finetune": "finetune",
    "finetune_rotate": "finetune_rotate",
    "pretrained_only": "evaluate",
}

SHORT = {"finetune_rotate": "ft_rotate", "pretrained_only": "pretrained"}  # terminal labels

# F8: an ε-greedy step picks one of the 6 actions uniformly; it disobeys the module
# unless it happens to pick the module's greedy action (1 in 6 when that is unique).
N_ACTIONS = 6
EPS_DISOBEY = 1.0 - 1.0 / N_ACTIONS
F8_THESIS = 0.10  # "not obeyed about 10% of times it has an action to offer"
F8_BAND = (0.05, 0.15)  # "about 10%": within 5 points of it

# F9: the most a perfect episode scores on each single-task map (docs/choices.md): 20
# items x 10 on the item maps; on shooting practice 8 kills x 100 less at least one
# shell (10) per kill = 720 (the thesis's 800 counts no shots).
MAP_MAXIMA = {
    "health_gathering": 200.0,
    "ammo_gathering": 200.0,
    "armor_gathering": 200.0,
    "shooting_practice": 720.0,
}
F9_CLOSE = 0.9  # "comes close to the maximum": at least 90% of it
F9_LAST = 0.2  # F9 reads each seed's training episodes in the last 20% of its steps

_EVAL_COLUMNS = ["seed", "eval_index", "train_step", "map", "score"]
_EPISODE_COLUMNS = [
    "seed",
    "map",
    "step_end",
    "steps",
    "score",
    "epsilon",
    "obey_shooting",
    "end_reason",
]
DATA_FILES = ("runs", "seed_evals", "seed_obey", "seed_maps")
_TEXT_COLUMNS = {
    c: str for c in ("run", "method", "commit", "config", "source", "modules", "eval_map", "map")
}
DATA_DIR = "data"

# ------------------------------------------------------------------------- the data


@dataclass
class FindingsData:
    """The per-seed tables the findings are computed from (all tidy, one row each):

    runs: run, method, seeds, commit, config (fingerprint of run.toml's [config]),
        source (the --from run), modules, eps_start, eps_end, eval_map
    seed_evals: run, seed, eval_index, train_step, episodes, score (mean over episodes)
    seed_obey: run, seed, episodes, steps, disobey, eps_disobey: the shooting module's
        disobedience over all finetuning episodes where it had signal (weighted by
        episode length) and what ε alone would give (ε (1 - 1/6), same weights)
    seed_maps: run, seed, map, episodes, score: finetune_rotate's mean training score per
        map over the last 20% of each seed's steps
    """

    runs: pd.DataFrame
    seed_evals: pd.DataFrame
    seed_obey: pd.DataFrame
    seed_maps: pd.DataFrame
    source: str = ""  # where it was read from (for the report's title)


def config_fingerprint(stored_config: dict) -> str:
    """10 hex digits of the SHA-256 of run.toml's [config] as stored (keys sorted): two
    runs with the same fingerprint ran with the same hyperparameters."""
    text = json.dumps(stored_config, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def find_run_dirs(root: Path) -> list[Path]:
    """The run directories directly under a grid's results folder (those with a run.toml)."""
    root = Path(root)
    if not root.is_dir():
        raise QdError(f"{root}: no such results folder")
    if has_run_toml(root):
        raise QdError(f"{root}: is one run; give the folder that holds the grid's runs")
    dirs = sorted(p for p in root.iterdir() if p.is_dir() and has_run_toml(p))
    if not dirs:
        raise QdError(f"{root}: no runs (folders with a run.toml) and no {DATA_DIR}/ tables")
    return dirs


def _run_row(path: Path) -> dict:
    run = load_run(path)
    toml = read_run_toml(path)
    cfg = run.config
    eps = cfg.methods["finetune_modules"].epsilon if cfg is not None else None
    seeds = run.meta.get("seeds") or []
    return {
        "run": run.name,
        "method": run.method,
        "seeds": len(seeds),
        "commit": str(run.meta.get("git_commit", "unknown"))[:7],
        "config": config_fingerprint(toml.stored_config),
        "source": Path(str(run.meta["from"])).name if run.meta.get("from") else "",
        "modules": ",".join(run.meta.get("modules") or []),
        "eps_start": eps.start if eps is not None else math.nan,
        "eps_end": eps.end if eps is not None else math.nan,
        "eval_map": cfg.evaluation.map if cfg is not None else "",
    }


def _seed_evals(name: str, path: Path) -> pd.DataFrame:
    ev = read_run(path, EVALS, _EVAL_COLUMNS)
    if ev.empty:
        raise QdError(f"{path}: evaluation logs hold no rows")
    g = ev.groupby(["seed", "eval_index"], sort=True)
    out = g.agg(
        train_step=("train_step", "median"), episodes=("score", "size"), score=("score", "mean")
    ).reset_index()
    out.insert(0, "run", name)
    return out


def _seed_obey(name: str, episodes: pd.DataFrame) -> pd.DataFrame:
    """Shooting disobedience per seed over all episodes where it had signal; episode
    length is the weight (the logs keep each episode's rate, not its signal steps)."""
    ep = episodes[episodes["obey_shooting"].notna() & (episodes["steps"] > 0)]
    rows = []
    for seed, g in ep.groupby("seed", sort=True):
        w = g["steps"].to_numpy(dtype=float)
        rows.append(
            {
                "run": name,
                "seed": int(seed),
                "episodes": len(g),
                "steps": int(w.sum()),
                "disobey": float(np.average(1.0 - g["obey_shooting"].to_numpy(float), weights=w)),
                "eps_disobey": float(
                    np.average(EPS_DISOBEY * g["epsilon"].to_numpy(float), weights=w)
                ),
            }
        )
    return pd.DataFrame(rows, columns=list(_EMPTY["seed_obey"]))


def _seed_maps(name: str, episodes: pd.DataFrame) -> pd.DataFrame:
    ep = episodes[episodes["end_reason"] != "budget"]  # a cut episode's score is partial
    last = ep.groupby("seed")["step_end"].transform("max")
    late = ep[ep["step_end"] > (1.0 - F9_LAST) * last]
    out = late.groupby(["seed", "map"], sort=True)["score"].agg(["size", "mean"]).reset_index()
    out = out.rename(columns={"size": "episodes", "mean": "score"})
    out.insert(0, "run", name)
    return out[list(_EMPTY["seed_maps"])]


_EMPTY = {
    "runs": (
        "run",
        "method",
        "seeds",
        "commit",
        "config",
        "source",
        "modules",
        "eps_start",
        "eps_end",
        "eval_map",
    ),
    "seed_evals": ("run", "seed", "eval_index", "train_step", "episodes", "score"),
    "seed_obey": ("run", "seed", "episodes", "steps", "disobey", "eps_disobey"),
    "seed_maps": ("run", "seed", "map", "episodes", "score"),
}


def collect(run_dirs: Sequence[Path], source: str = "") -> FindingsData:
    """Read the runs' logs into the per-seed tables (pretrain runs: provenance only)."""
    if not run_dirs:
        raise QdError("no run directories to compute findings from")
    runs, evals, obey, maps = [], [], [], []
    seen: dict[str, Path] = {}
    for path in run_dirs:
        row = _run_row(Path(path))
        if row["run"] in seen:
            raise QdError(f"runs {seen[row['run']]} and {path} have the same name {row['run']!r}")
        seen[row["run"]] = Path(path)
        runs.append(row)
        if row["method"] == "pretrain" or not run_files(path, EVALS):
            continue
        evals.append(_seed_evals(row["run"], Path(path)))
        if row["method"] in ("finetune", "finetune_rotate") and run_files(path, EPISODES):
            episodes = read_run(path, EPISODES, _EPISODE_COLUMNS)
            obey.append(_seed_obey(row["run"], episodes))
            if row["method"] == "finetune_rotate":
                maps.append(_seed_maps(row["run"], episodes))

    def frame(parts: list[pd.DataFrame], name: str) -> pd.DataFrame:
        parts = [p for p in parts if len(p)]
        if not parts:
            return pd.DataFrame(columns=list(_EMPTY[name]))
        return pd.concat(parts, ignore_index=True)

    return FindingsData(
        pd.DataFrame(runs, columns=list(_EMPTY["runs"])),
        frame(evals, "seed_evals"),
        frame(obey, "seed_obey"),
        frame(maps, "seed_maps"),
        source,
    )


def write_data(data: FindingsData, folder: Path) -> list[Path]:
    """The four tables as CSV in `folder` (kilobytes: per seed, not per episode)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name in DATA_FILES:
        path = folder / f"{name}.csv"
        write_bytes(path, getattr(data, name).to_csv(index=False, float_format="%.10g").encode())
        written.append(path)
    return written


def has_data(folder: Path) -> bool:
    return all((Path(folder) / DATA_DIR / f"{n}.csv").is_file() for n in DATA_FILES)


def read_data(folder: Path) -> FindingsData:
    """`write_data`'s tables back from `folder`/data/ (a findings folder)."""
    tables = {}
    for name in DATA_FILES:
        path = Path(folder) / DATA_DIR / f"{name}.csv"
        try:
            # Names and hashes as text ("0123456" is a commit, not a number).
            df = pd.read_csv(path, keep_default_na=False, na_values=[""], dtype=_TEXT_COLUMNS)
        except (OSError, ValueError, pd.errors.ParserError) as err:
            raise QdError(f"{path}: not a readable findings table ({err})") from None
        missing = [c for c in _EMPTY[name] if c not in df.columns]
        if missing:
            raise QdError(f"{path}: missing columns {', '.join(missing)}")
        for col in _TEXT_COLUMNS:
            if col in df:
                df[col] = df[col].fillna("")
        tables[name] = df
    return FindingsData(**tables, source=str(folder))


def load(results: Path) -> tuple[FindingsData, bool]:
    """A grid's results folder (its runs) or a findings folder (its data/ tables).
    Returns (data, whether it came from stored tables)."""
    results = Path(results)
    if has_data(results):
        return read_data(results), True
    return collect(find_run_dirs(results), str(results)), False


# ------------------------------------------------------------------- the statistics


@dataclass
class Part:
    """One tested statement: a statistic over seeds, its interval and its verdict."""

    label: str  # short, for the terminal: "train: final − start"
    statistic: str  # what is computed, in words
    side: str  # ">" / "<": the thesis's side of `threshold`; "in": inside `band`
    threshold: float = 0.0
    band: tuple[float, float] | None = None
    unit: str = "score"  # "score", "%" (a rate), "% of max"
    runs: tuple[str, ...] = ()
    counts: bool = True  # False: shown, but not part of the finding's verdict
    estimate: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    kind: str = ""  # "t", "paired t", "Welch t"
    n: str = ""  # seeds: "8" or "8 vs 8"
    n_min: int = 0
    episodes: int = 0
    poi: tuple[float, float, float] | None = None  # P(X > Y) [lo, hi], two-run parts
    poi_text: str = ""
    effect: float = math.nan  # the effect size the power line assumes
    effect_source: str = ""
    seeds_needed: int | None = None
    verdict: str = "not tested"
    note: str = ""


@dataclass
class Finding:
    key: str
    claim: str
    parts: list[Part] = field(default_factory=list)
    note: str = ""

    @property
    def verdict(self) -> str:
        return combine([p.verdict for p in self.parts if p.counts])

    @property
    def power_text(self) -> str:
        """Seeds per run for every counted part at once (the most any needs), and how many
        parts have no such number (an effect measured on the other side of the thesis)."""
        parts = [p for p in self.parts if p.counts and p.verdict != "not tested"]
        needs = [p.seeds_needed for p in parts if p.seeds_needed is not None]
        text = str(max(needs)) if needs else "–"
        if len(needs) < len(parts):
            text += f" ({len(parts) - len(needs)} of {len(parts)} parts: none)"
        return text


def verdict(lo: float, hi: float, side: str, threshold: float = 0.0, band=None) -> str:
    """The decision rule on one interval [lo, hi] (NaN: inconclusive, too few seeds).

    side ">" / "<": the thesis says the statistic is above / below `threshold`; "in": it
    says the statistic lies in `band` (lo_edge, hi_edge), e.g. "about 10%"."""
    if math.isnan(lo) or math.isnan(hi):
        return "inconclusive"
    if side == "in":
        a, b = band
        thesis, other = a <= lo and hi <= b, hi < a or lo > b
    elif side == ">":
        thesis, other = lo > threshold, hi < threshold
    elif side == "<":
        thesis, other = hi < threshold, lo > threshold
    else:
        raise QdError(f"unknown side {side!r} (expected >, < or in)")
    return "reproduced" if thesis else "contradicted" if other else "inconclusive"


def combine(verdicts: Sequence[str]) -> str:
    """A finding's verdict from its counted parts' (see the module docstring)."""
    tested = [v for v in verdicts if v != "not tested"]
    if not tested:
        return "not tested"
    if "contradicted" in tested:
        return "contradicted"
    if len(tested) == len(verdicts) and all(v == "reproduced" for v in tested):
        return "reproduced"
    return "inconclusive"


class _Grid:
    """Per-seed vectors of the grid's runs (pandas Series indexed by seed)."""

    def __init__(self, data: FindingsData):
        self.data = data
        self.runs = data.runs.set_index("run", drop=False)
        self.notes: list[str] = []

    def role(self, role: str) -> str | None:
        method = ROLES[role]
        names = list(self.runs.loc[self.runs["method"] == method, "run"])
        if len(names) == 1:
            return names[0]
        if role in names:
            return role
        if len(names) > 1:
            self.notes.append(
                f"{role}: several {method} runs ({', '.join(names)}), none named {role!r}: not used"
            )
        return None

    def epsilon_runs(self) -> list[tuple[float, str]]:
        """(ε, run) of the epsilon study's runs: finetune_modules of shooting alone with
        a constant ε; sorted by ε."""
        r = self.runs
        sel = r[(r["method"] == "finetune_modules") & (r["modules"] == "shooting")]
        sel = sel[np.isclose(sel["eps_start"].astype(float), sel["eps_end"].astype(float))]
        return sorted((float(e), n) for e, n in zip(sel["eps_end"], sel["run"], strict=True))

    def _evals(self, run: str) -> pd.DataFrame:
        ev = self.data.seed_evals
        return ev[ev["run"] == run]

    def has_evals(self, run: str | None) -> bool:
        return run is not None and len(self._evals(run)) > 0

    def level(self, run: str) -> tuple[pd.Series, int]:
        """An evaluate run's per-seed level (mean over all its episodes), episodes."""
        ev = self._evals(run)
        w = ev["episodes"].astype(float)
        s = (ev["score"] * w).groupby(ev["seed"]).sum() / w.groupby(ev["seed"]).sum()
        return s, int(ev["episodes"].sum())

    def at(self, run: str, which: str) -> tuple[pd.Series, int]:
        """Per-seed score at 'start' (evaluation 0), 'final' (the run's last evaluation)
        or 'after' (mean over evaluations 1..last); and the evaluation episodes used."""
        ev = self._evals(run)
        if self.runs.loc[run, "method"] == "evaluate":
            return self.level(run)
        last = int(ev["eval_index"].max())
        if which == "start":
            sel = ev[ev["eval_index"] == 0]
        elif which == "final":
            sel = ev[ev["eval_index"] == last]
        else:
            done = ev.groupby("seed")["eval_index"].max()
            keep = done.index[done == last]
            sel = ev[(ev["eval_index"] >= 1) & ev["seed"].isin(keep)]
        return sel.groupby("seed")["score"].mean(), int(sel["episodes"].sum())

    def eval_steps(self, run: str) -> tuple[int, ...]:
        ev = self._evals(run)
        return tuple(int(s) for s in ev.groupby("eval_index")["train_step"].median())

    def paired(self, a: str, b: str) -> bool:
        """Whether two runs start from the same pretrained seeds (pairable by seed)."""
        ra, rb = self.runs.loc[a], self.runs.loc[b]
        return bool(ra["source"]) and ra["source"] == rb["source"]


def _fmt(v: float, unit: str, signed: bool = False) -> str:
    if v is None or not math.isfinite(v):
        return "–"
    if unit == "score":
        return f"{v:+.0f}" if signed else f"{v:.0f}"
    return f"{100 * v:+.1f}" if signed else f"{100 * v:.1f}"


def estimate_text(p: Part, signed: bool | None = None) -> str:
    """'+410 [190, 675]' (scores) or '6.0 [5.2, 6.8]%' (rates and fractions)."""
    if math.isnan(p.estimate):
        return "–"
    signed = p.side != "in" and p.unit == "score" if signed is None else signed
    head = _fmt(p.estimate, p.unit, signed)
    ci = "" if math.isnan(p.lo) else f" [{_fmt(p.lo, p.unit)}, {_fmt(p.hi, p.unit)}]"
    return head + ci + ("" if p.unit == "score" else "%")


def _finish(p: Part, sd: float, groups: int, effect: float | None, source: str) -> Part:
    """The verdict and the power line of a part whose estimate and CI are set."""
    p.verdict = verdict(p.lo, p.hi, p.side, p.threshold, p.band)
    if sd == 0 and p.n_min < FEW_SEEDS:
        # A handful of seeds that happen to agree exactly (scores come in steps of 10)
        # give a t interval of zero width: no evidence of certainty, so no verdict.
        p.verdict = "inconclusive"
        p.note = (p.note + "; " if p.note else "") + "no spread across the seeds"
    if p.side == "in":
        # Both ends of the CI must fall inside the band; with the truth at the thesis's
        # value each end misses with about (1 - power) / 2, so each needs (1 + power) / 2.
        margin = effect if effect is not None else math.nan
        p.effect, p.effect_source = margin, source
        p.seeds_needed = stats.seeds_needed(margin, sd, groups=groups, power=(1 + POWER) / 2)
        return p
    if effect is None:  # the thesis gives no number: the effect measured here
        towards = (p.estimate - p.threshold) * (1 if p.side == ">" else -1)
        if not towards > 0:
            p.effect, p.effect_source = math.nan, "measured: on the other side"
            return p
        effect, source = abs(p.estimate - p.threshold), "measured"
    p.effect, p.effect_source = effect, source
    p.seeds_needed = stats.seeds_needed(effect, sd, groups=groups, power=POWER)
    return p


def one_sample(
    p: Part,
    values: pd.Series,
    episodes: int,
    *,
    kind: str = "paired t",
    effect: float | None = None,
    source: str = "measured",
) -> Part:
    """A mean of per-seed values (paired differences, rates) with its t interval."""
    x = values.dropna().to_numpy(dtype=float)
    if x.size == 0:
        p.note = "no seeds"
        return p
    mean, lo, hi = stats.mean_ci(x, method="t", confidence=CONFIDENCE)
    p.estimate, p.lo, p.hi = float(mean[0]), float(lo[0]), float(hi[0])
    p.kind, p.n, p.n_min, p.episodes = kind, str(x.size), int(x.size), int(episodes)
    sd = float(np.std(x, ddof=1)) if x.size > 1 else math.nan
    return _finish(p, sd, 1, effect, source)


def two_sample(
    p: Part,
    x: pd.Series,
    y: pd.Series,
    episodes: int,
    *,
    effect: float | None = None,
    source: str = "measured",
) -> Part:
    """mean(x) - mean(y) of two independent runs (Welch), with P(X > Y)."""
    xa, ya = x.dropna().to_numpy(dtype=float), y.dropna().to_numpy(dtype=float)
    if xa.size == 0 or ya.size == 0:
        p.note = "no seeds"
        return p
    p.estimate, p.lo, p.hi, _ = stats.welch_ci(xa, ya, confidence=CONFIDENCE)
    p.kind, p.n, p.n_min = "Welch t", f"{xa.size} vs {ya.size}", int(min(xa.size, ya.size))
    p.episodes = int(episodes)
    p.poi = stats.probability_of_improvement_ci(xa, ya, confidence=CONFIDENCE)
    p.poi_text = f"P = {p.poi[0]:.2f} [{p.poi[1]:.2f}, {p.poi[2]:.2f}]"
    sds = [np.std(a, ddof=1) for a in (xa, ya) if a.size > 1]
    sd = float(np.sqrt(np.mean(np.square(sds)))) if len(sds) == 2 else math.nan
    return _finish(p, sd, 2, effect, source)


def _missing(p: Part, needed: Sequence[str | None], names: Sequence[str]) -> bool:
    """Marks `p` not tested when a run it needs is absent; returns whether it was."""
    absent = [n for n, r in zip(names, needed, strict=True) if r is None]
    if absent:
        p.verdict, p.note = "not tested", f"runs missing: {', '.join(absent)}"
        return True
    return False


class _Builder:
    def __init__(self, data: FindingsData):
        self.g = _Grid(data)
        g = self.g
        self.r = {role: g.role(role) for role in ROLES}
        self.r = {k: (v if g.has_evals(v) else None) for k, v in self.r.items()}

    # -- building blocks

    def change(
        self, role: str, a: str, b: str, label: str, statistic: str, side: str, **kw
    ) -> Part:
        """Within one run, paired by seed: its `a` minus its `b` (start/final/after)."""
        run = self.r[role]
        p = Part(label, statistic, side, runs=(run,) if run else ())
        if _missing(p, [run], [role]):
            return p
        x, ex = self.g.at(run, a)
        y, ey = self.g.at(run, b)
        common = x.index.intersection(y.index)
        return one_sample(p, x[common] - y[common], ex + ey, **kw)

    def compare(
        self,
        role_x: str,
        role_y: str,
        which: str,
        label: str,
        statistic: str,
        side: str = ">",
        *,
        ref: Callable | None = None,
        **kw,
    ) -> Part:
        """Between two runs: x's `which` minus y's (paired by seed when they start from
        the same pretrained seeds, else Welch). `ref` replaces y's values."""
        rx, ry = self.r[role_x], self.r[role_y]
        p = Part(label, statistic, side, runs=tuple(r for r in (rx, ry) if r))
        if _missing(p, [rx, ry], [role_x, role_y]):
            return p
        x, ex = self._values(rx, which)
        y, ey = ref(ry) if ref is not None else self._values(ry, which)
        if ref is None and self.g.paired(rx, ry):
            common = x.index.intersection(y.index)
            return one_sample(p, x[common] - y[common], ex + ey, **kw)
        return two_sample(p, x, y, ex + ey, **kw)

    def _values(self, run: str, which: str) -> tuple[pd.Series, int]:
        if which == "gain":  # mean over the evaluations after the start, minus the start
            after, ea = self.g.at(run, "after")
            start, es = self.g.at(run, "start")
            common = after.index.intersection(start.index)
            return after[common] - start[common], ea + es
        return self.g.at(run, which)

    def untrained(self, _run: str) -> tuple[pd.Series, int]:
        """The untrained agent's validation score: train's (else rotate's) evaluation 0,
        all weights at their initial value."""
        src = self.r["train"] or self.r["rotate"]
        return self.g.at(src, "start")

    # -- the findings

    def f1(self) -> Finding:
        f = Finding("F1", "every method learns: each ends above the untrained agent")
        f.parts += [
            self.change(
                "train",
                "final",
                "start",
                "train: final − start",
                "train's final evaluation minus its start (untrained), per seed",
                ">",
            ),
            self.change(
                "rotate",
                "final",
                "start",
                "rotate: final − start",
                "rotate's final evaluation minus its start (untrained), per seed",
                ">",
            ),
        ]
        for role in ("finetune", "finetune_rotate", "pretrained_only"):
            base = self.r["train"] or self.r["rotate"]
            p = self.compare(
                role,
                "train" if self.r["train"] else "rotate",
                "final",
                f"{SHORT.get(role, role)}: final − untrained",
                f"{role}'s final score minus the untrained agent's (train's evaluation 0), Welch",
                ref=self.untrained,
            )
            if base is None:
                p.note = "runs missing: train and rotate (the untrained agent)"
            f.parts.append(p)
        return f

    def f2(self) -> Finding:
        f = Finding("F2", "full task only (train) learns slowest and ends lowest")
        for role in ("rotate", "finetune", "finetune_rotate", "pretrained_only"):
            f.parts.append(
                self.compare(
                    role,
                    "train",
                    "final",
                    f"{SHORT.get(role, role)} − train: final",
                    f"{role}'s final score minus train's",
                )
            )
        f.parts.append(self.speed())
        return f

    def speed(self) -> Part:
        p = self.compare(
            "rotate",
            "train",
            "gain",
            "rotate − train: mean gain",
            "learning speed: the mean over a run's evaluations after the start "
            "of its gain over the start, rotate minus train",
        )
        rx, ry = self.r["rotate"], self.r["train"]
        if rx and ry and self.g.eval_steps(rx) != self.g.eval_steps(ry):
            p.note = "the two runs evaluate at different steps"
        return p

    def f3(self) -> Finding:
        f = Finding("F3", "task rotation beats single-map training and learns faster")
        f.parts += [
            self.compare(
                "rotate",
                "train",
                "final",
                "rotate − train: final",
                "rotate's final score minus train's",
            ),
            self.compare(
                "rotate",
                "finetune",
                "final",
                "rotate − finetune: final",
                "rotate's final score minus finetune's (the other single-map method, thesis 7.2)",
            ),
            self.speed(),
        ]
        return f

    def f4(self) -> Finding:
        f = Finding("F4", "finetuning on the full task drops, and never recovers its start")
        effect, source = None, "measured"
        ft, tr = self.r["finetune"], self.r["train"]
        if ft and tr:
            # Thesis 7.2: it "drops ... to the level similar to or even worse than without
            # pretraining": from finetune's start down to train's final level.
            effect = float(self.g.at(ft, "start")[0].mean() - self.g.at(tr, "final")[0].mean())
            source = "thesis: down to train's final level"
            if not effect > 0:
                effect, source = None, "measured"
        f.parts += [
            self.change(
                "finetune",
                "after",
                "start",
                "finetune: after − start",
                "finetune's mean evaluation after the start minus its start, per seed",
                "<",
                effect=effect,
                source=source,
            ),
            self.change(
                "finetune",
                "final",
                "start",
                "finetune: final − start",
                "finetune's final evaluation minus its start, per seed",
                "<",
                effect=effect,
                source=source,
            ),
        ]
        return f

    def f5(self) -> Finding:
        f = Finding(
            "F5", "finetuning with rotation drops less and recovers; best of the jointly trained"
        )
        f.parts += [
            self.compare(
                "finetune_rotate",
                "finetune",
                "gain",
                "ft_rotate − ft: drop",
                "finetune_rotate's drop (mean after the start minus the start) minus finetune's",
            ),
            self.change(
                "finetune_rotate",
                "final",
                "start",
                "ft_rotate: final − start",
                "finetune_rotate's final evaluation minus its start, per seed",
                ">",
            ),
        ]
        for role in ("train", "rotate", "finetune"):
            f.parts.append(
                self.compare(
                    "finetune_rotate",
                    role,
                    "final",
                    f"ft_rotate − {role}: final",
                    f"finetune_rotate's final score minus {role}'s",
                )
            )
        f.note = (
            "The thesis's own text (7.2) says finetuning with rotation does not recover "
            "its start; SPEC's F5 says it recovers, and is what is tested."
        )
        return f

    def f6(self) -> Finding:
        f = Finding("F6", "the pretrained modules without further training are best of all")
        for role in ("train", "rotate", "finetune", "finetune_rotate"):
            short = SHORT.get(role, role)
            f.parts.append(
                self.compare(
                    "pretrained_only",
                    role,
                    "final",
                    f"pretrained − {short}: final",
                    f"pretrained only's level minus {role}'s final score",
                )
            )
        return f

    def f7(self) -> Finding:
        f = Finding("F7", "more ε while finetuning shooting alone lowers the validation score")
        runs = self.g.epsilon_runs()
        names = tuple(n for _, n in runs)
        slope = Part(
            "slope per +0.1 ε",
            "per seed, the least-squares slope of the final "
            "score on ε across the epsilon runs (per 0.1 of ε), paired by seed",
            "<",
            runs=names,
        )
        ends = Part(
            "lowest ε − highest ε",
            "final score at the lowest ε minus at the highest, paired by seed",
            ">",
            runs=names,
            counts=False,
        )
        f.parts += [slope, ends]
        if len({e for e, _ in runs}) < 2:
            for p in f.parts:
                p.verdict = "not tested"
                p.note = "runs missing: finetune_modules of shooting at two or more constant ε"
            return f
        finals, episodes = [], 0
        for _, name in runs:
            s, e = self.g.at(name, "final")
            finals.append(s)
            episodes += e
        table = pd.concat(finals, axis=1, join="inner")
        eps = np.array([e for e, _ in runs])
        centred = eps - eps.mean()
        per_seed = (table.to_numpy() - table.to_numpy().mean(axis=1, keepdims=True)) @ centred
        per_seed = per_seed / np.sum(centred**2) * 0.1
        one_sample(slope, pd.Series(per_seed, index=table.index), episodes)
        one_sample(ends, table.iloc[:, 0] - table.iloc[:, -1], episodes)
        f.note = "ε: " + ", ".join(f"{e:.2f} ({n})" for e, n in runs)
        return f

    def f8(self) -> Finding:
        f = Finding(
            "F8",
            "while finetuning, the shooting module is disobeyed about 10% of "
            "the time it has an action to offer",
        )
        ob = self.g.data.seed_obey
        for role, counts in (("finetune", True), ("finetune_rotate", False)):
            run = self.r[role]
            short = SHORT.get(role, role)
            total = Part(
                f"{short}: disobeyed",
                f"{role}: share of the steps with shooting "
                "signal at which the action taken was not one of its greedy actions "
                "(all finetuning episodes, weighted by length), per seed",
                "in",
                band=F8_BAND,
                unit="%",
                runs=(run,) if run else (),
                counts=counts,
            )
            beyond = Part(
                f"{short}: beyond ε",
                f"{role}: disobedience minus ε's own share ε (1 − 1/6), per seed",
                ">",
                unit="%",
                runs=(run,) if run else (),
                counts=False,
            )
            f.parts += [total, beyond]
            if _missing(total, [run], [role]) | _missing(beyond, [run], [role]):
                continue
            rows = ob[ob["run"] == run].set_index("seed")
            if rows.empty:
                total.verdict = beyond.verdict = "not tested"
                total.note = beyond.note = f"{role}: no episode logs with shooting signal"
                continue
            one_sample(
                total,
                rows["disobey"],
                int(rows["episodes"].sum()),
                kind="t",
                effect=F8_THESIS - F8_BAND[0],
                source="thesis: 10% (band ±5)",
            )
            one_sample(beyond, rows["disobey"] - rows["eps_disobey"], int(rows["episodes"].sum()))
            share = rows["eps_disobey"].mean() / rows["disobey"].mean()
            total.note = f"ε alone: {100 * rows['eps_disobey'].mean():.1f}% ({share:.0%} of it)"
        return f

    def f9(self) -> Finding:
        f = Finding(
            "F9",
            "finetuning with rotation comes close to the maximum on the item and shooting maps",
        )
        run = self.r["finetune_rotate"]
        maps = self.g.data.seed_maps
        for m, top in MAP_MAXIMA.items():
            p = Part(
                f"{m.split('_')[0]}: score / {top:.0f}",
                f"finetune_rotate's mean training score on {m} over the last 20% of "
                f"each seed's steps, as a share of the maximum {top:.0f}",
                ">",
                threshold=F9_CLOSE,
                unit="% of max",
                runs=(run,) if run else (),
            )
            f.parts.append(p)
            if _missing(p, [run], ["finetune_rotate"]):
                continue
            rows = maps[(maps["run"] == run) & (maps["map"] == m)].set_index("seed")
            if rows.empty:
                p.verdict, p.note = "not tested", f"no {m} episodes in the last 20%"
                continue
            one_sample(
                p,
                rows["score"] / top,
                int(rows["episodes"].sum()),
                kind="t",
                effect=1.0 - F9_CLOSE,
                source="thesis: at the maximum",
            )
        f.note = (
            f"close = at least {F9_CLOSE:.0%} of the maximum; maxima: items 20 x 10 = "
            "200, shooting 8 x (100 − 10) = 720"
        )
        return f


def compute(data: FindingsData) -> tuple[list[Finding], list[str]]:
    """Every finding F1-F9 from the per-seed tables, and notes (ambiguous runs)."""
    b = _Builder(data)
    found = [b.f1(), b.f2(), b.f3(), b.f4(), b.f5(), b.f6(), b.f7(), b.f8(), b.f9()]
    return found, b.g.notes


# ------------------------------------------------------------------------ rendering


def _n_text(p: Part) -> str:
    if not p.n:
        return "–"
    return p.n + ("*" if p.n_min < FEW_SEEDS else "")


def _needed_text(n: int | None) -> str:
    return "–" if n is None else str(n)


def render_text(findings: Sequence[Finding], notes: Sequence[str] = ()) -> str:
    """The terminal table: one line per finding and per part, under 80 columns (the long
    numbers are in the Markdown and CSV)."""
    lines = [f"{'':4}{'verdict':<15}{'statistic':<29}{'estimate [95% CI]':<22}{'seeds':>8}"]
    for f in findings:
        lines.append(f"{f.key:<4}{f.verdict:<15}{_clip(f.claim, 59)}")
        for p in f.parts:
            v = (
                p.verdict
                if p.counts
                else f"({p.verdict})"
                if p.verdict != "not tested"
                else ("(info)")
            )
            est = estimate_text(p) if p.verdict != "not tested" else _clip(p.note, 21)
            lines.append(
                f"{'':4}{_clip(v, 14):<15}{_clip(p.label, 28):<29}{est:<22}{_n_text(p):>8}"
            )
    lines.append(f"* fewer than {FEW_SEEDS} seeds; (…): not part of the verdict")
    lines += [f"note: {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 1] + "…"


def _md_line(cells: Sequence[str]) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def _part_summary(p: Part) -> str:
    if p.verdict == "not tested":
        return f"{p.label}: {p.note}"
    extra = f", {p.poi_text}" if p.poi_text else ""
    flag = "" if p.counts else " (info)"
    return f"{p.label}: {estimate_text(p)}{extra} ({p.verdict}){flag}"


def _provenance(data: FindingsData, names: Sequence[str]) -> tuple[list[str], list[str]]:
    runs = data.runs.set_index("run")
    commits = sorted({str(runs.loc[n, "commit"]) for n in names if n in runs.index})
    configs = [f"{n}:{runs.loc[n, 'config']}" for n in names if n in runs.index]
    return commits, configs


def readme_block(findings: Sequence[Finding], data: FindingsData) -> str:
    """The rule and the one-row-per-finding table: what README.md's Findings section
    holds between its markers (`update_readme`)."""
    used = sorted({r for f in findings for p in f.parts for r in p.runs})
    commits, _ = _provenance(data, used)
    seeds = sorted({int(s) for s in data.runs.loc[data.runs["run"].isin(used), "seeds"]})
    out = [
        f"Decision rule, applied by `qd findings`: {RULE}; {COMBINE}. {INTERVALS}. Seeds per "
        f"run: {', '.join(map(str, seeds)) or '–'}; runs at commit "
        f"{', '.join(f'`{c}`' for c in commits) or '–'}. * = fewer than {FEW_SEEDS} seeds.",
        "",
        _md_line(
            [
                "",
                "thesis finding",
                "verdict",
                "numbers (95% CI across seeds)",
                "seeds",
                "seeds for 80% power",
            ]
        ),
        _md_line(["---"] * 6),
    ]
    for f in findings:
        seeds_col = sorted({_n_text(p) for p in f.parts if p.counts and p.n})
        out.append(
            _md_line(
                [
                    f.key,
                    f.claim,
                    f"**{f.verdict}**",
                    "; ".join(_part_summary(p) for p in f.parts),
                    ", ".join(seeds_col) or "–",
                    f.power_text,
                ]
            )
        )
    return "\n".join(out) + "\n"


def render_markdown(
    findings: Sequence[Finding], data: FindingsData, notes: Sequence[str] = ()
) -> str:
    """findings.md: the README block, then every part in detail, then the runs."""
    out = [
        "# The thesis's findings",
        "",
        readme_block(findings, data),
        "## Parts",
        "",
        "Power: seeds per run for an interval on the thesis's side with 80% chance, given "
        "this grid's per-seed spread and the effect named (the thesis's where it gives "
        "one in these units, else the one measured here).",
        "",
    ]
    for f in findings:
        out += [f"### {f.key}: {f.claim} — {f.verdict}", ""]
        if f.note:
            out += [f.note, ""]
        out.append(
            _md_line(
                [
                    "part",
                    "statistic",
                    "interval",
                    "estimate [95% CI]",
                    "thesis's side",
                    "seeds",
                    "episodes",
                    "P(X > Y) [95% CI]",
                    "effect for power",
                    "seeds for 80% power",
                    "verdict",
                    "runs (commit, config)",
                    "note",
                ]
            )
        )
        out.append(_md_line(["---"] * 13))
        for p in f.parts:
            commits, configs = _provenance(data, p.runs)
            out.append(
                _md_line(
                    [
                        p.label + ("" if p.counts else " (info)"),
                        p.statistic,
                        p.kind or "–",
                        estimate_text(p),
                        _side_text(p),
                        _n_text(p),
                        str(p.episodes or "–"),
                        p.poi_text.removeprefix("P = ") or "–",
                        _effect_text(p),
                        _needed_text(p.seeds_needed),
                        p.verdict,
                        "; ".join(configs) + (f" @ {', '.join(commits)}" if commits else ""),
                        p.note,
                    ]
                )
            )
        out.append("")
    out += [
        "## Runs",
        "",
        _md_line(["run", "method", "seeds", "commit", "config fingerprint"]),
        _md_line(["---"] * 5),
    ]
    for r in data.runs.itertuples():
        out.append(_md_line([r.run, r.method, str(r.seeds), f"`{r.commit}`", f"`{r.config}`"]))
    out += [""] + [f"Note: {n}" for n in notes]
    return "\n".join(out).rstrip() + "\n"


def _side_text(p: Part) -> str:
    if p.side == "in":
        return f"in [{_fmt(p.band[0], p.unit)}, {_fmt(p.band[1], p.unit)}]%"
    thr = _fmt(p.threshold, p.unit) + ("" if p.unit == "score" else "%")
    return f"{p.side} {thr}"


def _effect_text(p: Part) -> str:
    if math.isnan(p.effect):
        return p.effect_source or "–"
    return f"{_fmt(p.effect, p.unit)}{'' if p.unit == 'score' else '%'} ({p.effect_source})"


CSV_COLUMNS = (
    "finding",
    "finding_verdict",
    "part",
    "counts",
    "statistic",
    "interval",
    "estimate",
    "lo",
    "hi",
    "side",
    "threshold",
    "band_lo",
    "band_hi",
    "unit",
    "seeds",
    "min_seeds",
    "few_seeds",
    "episodes",
    "poi",
    "poi_lo",
    "poi_hi",
    "effect",
    "effect_source",
    "seeds_needed",
    "verdict",
    "runs",
    "commits",
    "configs",
    "note",
)


def render_csv(findings: Sequence[Finding], data: FindingsData) -> str:
    """findings.csv: one row per part, every number unrounded."""
    rows = []
    for f in findings:
        for p in f.parts:
            commits, configs = _provenance(data, p.runs)
            poi = p.poi or (math.nan, math.nan, math.nan)
            band = p.band or (math.nan, math.nan)
            rows.append(
                {
                    "finding": f.key,
                    "finding_verdict": f.verdict,
                    "part": p.label,
                    "counts": p.counts,
                    "statistic": p.statistic,
                    "interval": p.kind,
                    "estimate": p.estimate,
                    "lo": p.lo,
                    "hi": p.hi,
                    "side": p.side,
                    "threshold": p.threshold if p.side != "in" else math.nan,
                    "band_lo": band[0],
                    "band_hi": band[1],
                    "unit": p.unit,
                    "seeds": p.n,
                    "min_seeds": p.n_min,
                    "few_seeds": 0 < p.n_min < FEW_SEEDS,
                    "episodes": p.episodes,
                    "poi": poi[0],
                    "poi_lo": poi[1],
                    "poi_hi": poi[2],
                    "effect": p.effect,
                    "effect_source": p.effect_source,
                    "seeds_needed": p.seeds_needed,
                    "verdict": p.verdict,
                    "runs": ";".join(p.runs),
                    "commits": ";".join(commits),
                    "configs": ";".join(configs),
                    "note": p.note,
                }
            )
    buf = io.StringIO()
    pd.DataFrame(rows, columns=list(CSV_COLUMNS)).to_csv(buf, index=False, float_format="%.6g")
    return buf.getvalue()


# --------------------------------------------------------------------------- output

README_BEGIN = "<!-- findings:begin -->"
README_END = "<!-- findings:end -->"


def write_report(findings, data, notes, out: Path, *, with_data: bool) -> list[Path]:
    """findings.md and findings.csv in `out`, and (with_data) the tables in out/data/."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in (
        ("findings.md", render_markdown(findings, data, notes)),
        ("findings.csv", render_csv(findings, data)),
    ):
        write_bytes(out / name, text.encode())
        written.append(out / name)
    if with_data:
        written += write_data(data, out / DATA_DIR)
    return written


def replace_block(text: str, block: str, where: str = "README") -> str:
    """`text` with what lies between the findings markers replaced by `block`."""
    if text.count(README_BEGIN) != 1 or text.count(README_END) != 1:
        raise QdError(f"{where}: needs exactly one {README_BEGIN} and one {README_END} line")
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{block}{README_END}{tail}"


def readme_table(text: str, where: str = "README") -> str:
    """What lies between the findings markers of `text` (for the README test)."""
    if text.count(README_BEGIN) != 1 or text.count(README_END) != 1:
        raise QdError(f"{where}: needs exactly one {README_BEGIN} and one {README_END} line")
    return text.split(README_BEGIN, 1)[1].split(README_END, 1)[0].removeprefix("\n")


def check_readme(path: Path) -> str:
    """The text of a README to update, refused (QdError) unless it has the markers; called
    before anything is computed or written."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise QdError(f"{path}: cannot read ({err.strerror or err})") from None
    readme_table(text, str(path))
    return text


def update_readme(path: Path, findings, data) -> None:
    text = check_readme(path)
    block = replace_block(text, readme_block(findings, data), str(path))
    write_bytes(Path(path), block.encode())


def declares_findings(findings: Sequence[Finding]) -> bool:
    """Whether a grid "declares its findings": at least one finding could be tested on
    its runs (decided from the runs themselves, no config key). `qd experiment run` then
    writes them at the end; a grid of other runs (e.g. the arbitrators') gets none."""
    return any(f.verdict != "not tested" for f in findings)
