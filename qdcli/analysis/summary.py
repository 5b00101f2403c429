"""Per-run summary statistics for `qd summary`: final scores with CIs, IQM, obey rates.

The seed is the unit: a seed's final evaluation score is the mean over the episodes of
its last evaluation (its highest eval_index; for an evaluate run, all its episodes).
Across seeds: mean with a 95% CI (Student's t by default: a percentile bootstrap over a
handful of seeds is too narrow), IQM with a bootstrap CI, the best seed. Obey rates
are each seed's mean over its training episodes in the last 10% of its training steps,
then averaged over seeds. A pretrain run gives one row per module (phase): its
evaluations are on that module's own map.

Ranking: among the rows evaluated on the same map(s), each pair's P(X > Y) comes with
Newcombe's score interval (it does not collapse to 1.00 [1.00, 1.00] at 4 seeds), each
row's `p_beats_others` is
its mean probability of improvement over every other such row (P(X > Y) where it is X,
1 - P(X > Y) where it is Y), and `rank` orders rows by it (1 = best; equal values share
the better rank). Each row also names its `agent`: the arbitrator of its run's config
(`experiments/arbitrators.toml`'s summary ranks the arbitrators), or a baseline's
algorithm and observations (`qd baseline`, e.g. ppo-features).

`summarize` returns plain DataFrames; `render_*` turn them into a rich table, CSV or
Markdown text. Nothing here prints.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from rich import box
from rich.table import Table
from rich.text import Text

from qdcli.analysis import plots, stats
from qdcli.analysis.drawn import Drawn
from qdcli.analysis.run_data import load_run, run_label
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, read_run

FORMATS = ("table", "csv", "markdown")
POI_CI = "Newcombe score interval"  # pairs' P(X > Y) intervals: stats.newcombe_interval
LAST_FRACTION = 0.10  # obey rates: the last 10% of each seed's training steps
_EVAL_COLUMNS = ["seed", "phase", "map", "eval_index", "score"]
_EPISODE_COLUMNS = ["seed", "phase", "step_end"]  # and every obey_<module> column


def obey_columns(frame: pd.DataFrame) -> list[str]:
    """The obey_<module> columns of an episodes frame, in the run's module order."""
    return [c for c in frame.columns if c.startswith("obey_")]


def final_scores(evals: pd.DataFrame) -> pd.Series:
    """Each seed's mean score over the episodes of its last evaluation (index = seed)."""
    last = evals.groupby("seed")["eval_index"].transform("max")
    return evals[evals["eval_index"] == last].groupby("seed")["score"].mean()


def obey_rates(episodes: pd.DataFrame, fraction: float = LAST_FRACTION) -> dict[str, float]:
    """Mean obey rate per module over each seed's last `fraction` of training steps.

    episodes: one phase's rows (seed, step_end, obey_<m>). A seed's window is episodes
    ending after (1 - fraction) x its last step_end; seed means are averaged (NaN
    where a module never had a signal).
    """
    last = episodes.groupby("seed")["step_end"].transform("max")
    tail = episodes[episodes["step_end"] > (1.0 - fraction) * last]
    obey = obey_columns(episodes)
    per_seed = tail.groupby("seed")[obey].mean()
    return {c.removeprefix("obey_"): float(per_seed[c].mean()) for c in obey}


def _steps_per_seed(episodes: pd.DataFrame) -> int:
    """The fewest learning steps any seed completed (phases' counters added up)."""
    per = episodes.groupby(["seed", "phase"])["step_end"].max().groupby("seed").sum()
    return int(per.min())


def _row(run, phase, evals, episodes, ci, n_boot, seed) -> dict:
    scores = final_scores(evals)
    x = scores.to_numpy(dtype=float)
    # A fresh generator per statistic: a row's numbers do not depend on the other runs.
    mean, lo, hi = stats.mean_ci(x, method=ci, n_boot=n_boot, rng=np.random.default_rng(seed))
    q, qlo, qhi = stats.iqm_ci(x, n_boot=n_boot, rng=np.random.default_rng(seed))
    row = {
        "run": run.name,
        "label": run_label(run),
        "method": run.method,
        "agent": run.meta.get("agent")
        or (run.config.agent.arbitrator if run.config else "q_decomposition"),
        "phase": phase,
        "eval_map": ", ".join(sorted(evals["map"].unique())),
        "seeds": int(len(x)),
        "steps": _steps_per_seed(episodes) if episodes is not None else 0,
        "final_mean": float(mean[0]),
        "final_lo": float(lo[0]),
        "final_hi": float(hi[0]),
        "final_ci": ci,  # how final_lo/hi were made: "t" or "bootstrap"
        "iqm": q,
        "iqm_lo": qlo,
        "iqm_hi": qhi,
        "max": float(x.max()),
        "best_seed": int(scores.idxmax()),
    }
    rates = obey_rates(episodes) if episodes is not None else {}
    row.update({f"obey_{m}": v for m, v in rates.items()})
    row["episodes"] = int(len(episodes)) if episodes is not None else 0
    row["_scores"] = x
    return row


def summarize(
    run_dirs: Sequence[Path], *, ci: str = "t", n_boot: int = 2000, seed: int = 0
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(rows, pairs) for the given runs.

    rows: one per run (one per module for a pretrain run) with seeds, steps (per seed),
    final_mean/lo/hi, iqm/lo/hi, max, best_seed, obey_<module>, episodes.
    pairs: for every two rows evaluated on the same map(s), the probability that the
    first row's method beats the second's on final scores, with its Newcombe interval
    (columns x, y, poi, lo, hi). Empty with fewer than two such rows.
    """
    if not run_dirs:
        raise QdError("no run directories given (qd summary RUN...)")
    if ci not in stats.METHODS:
        raise QdError(f"--ci: expected one of {', '.join(stats.METHODS)}, got {ci!r}")
    rows = []
    for path in run_dirs:
        run = load_run(path)
        evals = read_run(run.path, EVALS, _EVAL_COLUMNS)
        if evals.empty:
            raise QdError(f"{run.path}: evaluation logs hold no rows")
        episodes = None
        if run.method != "evaluate":
            episodes = read_run(run.path, EPISODES)
            if episodes.empty:
                raise QdError(f"{run.path}: episode logs hold no rows")
            episodes = episodes[_EPISODE_COLUMNS + obey_columns(episodes)]
        phases = list(evals["phase"].unique()) if run.method == "pretrain" else [None]
        for phase in phases:
            ev = evals if phase is None else evals[evals["phase"] == phase]
            ep = episodes
            if phase is not None and episodes is not None:
                ep = episodes[episodes["phase"] == phase]
            rows.append(_row(run, phase or run.method, ev, ep, ci, n_boot, seed))
    pairs = []
    for a, b in itertools.combinations(rows, 2):
        if a["eval_map"] != b["eval_map"]:
            continue
        p, lo, hi = stats.probability_of_improvement_ci(a["_scores"], b["_scores"])
        pairs.append({"x": _label(a), "y": _label(b), "poi": p, "lo": lo, "hi": hi})
    table = pd.DataFrame([{k: v for k, v in r.items() if k != "_scores"} for r in rows])
    pairs = pd.DataFrame(pairs, columns=["x", "y", "poi", "lo", "hi"])
    return _ranked(table, [_label(r) for r in rows], pairs), pairs


def _ranked(table: pd.DataFrame, labels: list[str], pairs: pd.DataFrame) -> pd.DataFrame:
    """The rows with p_beats_others and rank (see the module docstring)."""
    wins: dict[str, list[float]] = {label: [] for label in labels}
    for p in pairs.itertuples():
        wins[p.x].append(p.poi)
        wins[p.y].append(1.0 - p.poi)
    table["p_beats_others"] = [float(np.mean(wins[lb])) if wins[lb] else math.nan for lb in labels]
    table["rank"] = (
        table.groupby("eval_map")["p_beats_others"]
        .rank(ascending=False, method="min")
        .astype("Int64")
    )
    return table


def _label(row) -> str:
    """A row's name in tables: the run's label, and a pretrain row's module."""
    name = row["label"]
    return name if row["phase"] == row["method"] else f"{name} [{row['phase']}]"


# ------------------------------------------------------------------------- rendering


def _num(v: float, digits: int = 1, compact: bool = False) -> str:
    """compact (the terminal's tables): no decimals from 100 up, where they say nothing
    that the seeds' spread does not drown."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.0f}" if compact and abs(v) >= 100 else f"{v:.{digits}f}"


def _ci(m: float, lo: float, hi: float, digits: int = 1, compact: bool = False) -> str:
    if math.isnan(lo) or math.isnan(hi):
        return _num(m, digits, compact)
    return f"{_num(m, digits, compact)} [{_num(lo, digits, compact)}, {_num(hi, digits, compact)}]"


def display_rows(rows: pd.DataFrame, *, compact: bool = False) -> tuple[list[str], list[list[str]]]:
    """Human-readable header and cells (CIs as 'mean [lo, hi]'; compact: see _num)."""
    header = ["run", "method", "seeds", "steps/seed", "eval map", "final mean [95% CI]",
              "IQM [95% CI]", "max", "best seed", _obey_header(rows),
              "episodes", "agent", "P(> others)", "rank"]  # fmt: skip
    cells = []
    for _, r in rows.iterrows():
        label = _label(r)
        cells.append(
            [
                label,
                r["method"],
                str(r["seeds"]),
                f"{r['steps']:,}",
                r["eval_map"],
                _ci(r["final_mean"], r["final_lo"], r["final_hi"], compact=compact),
                _ci(r["iqm"], r["iqm_lo"], r["iqm_hi"], compact=compact),
                _num(r["max"], compact=compact),
                str(r["best_seed"]),
                "/".join(_num(r[c], 2) for c in obey_columns(rows)),
                f"{r['episodes']:,}",
                r["agent"],
                _num(r["p_beats_others"], 2),
                "-" if pd.isna(r["rank"]) else str(r["rank"]),
            ]
        )
    return header, cells


def display_pairs(pairs: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    header = ["X", "Y", f"P(X > Y) [95% CI, {POI_CI}]"]
    cells = [[p["x"], p["y"], _ci(p["poi"], p["lo"], p["hi"], 2)] for _, p in pairs.iterrows()]
    return header, cells


# The terminal gets narrow tables instead of one too wide for 80 columns: numbers never
# wrap or shrink (no_wrap), names fold onto more lines when the width is short.
_TERMINAL_TABLES = (
    ("final evaluation", ("run", "seeds", "mean [95% CI]", "IQM [95% CI]", "P(> others)",
                          "rank")),
    ("runs", ("run", "method", "steps/seed", "eval map", "max", "best seed")),
    ("obey rates late in training (last 10% of steps), training episodes",
     ("run", "agent", "episodes", "obey")),
)  # fmt: skip
_TEXT_COLUMNS = ("run", "method", "eval map", "agent", "X", "Y")


def _terminal_table(title: str, header: list[str], cells: list[list[str]]) -> Table:
    t = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False)
    for j, h in enumerate(header):
        text = h in _TEXT_COLUMNS
        widest = max((len(row[j]) for row in cells), default=len(h))
        t.add_column(
            h, justify="left" if text else "right", no_wrap=not text, overflow="fold",
            min_width=min(widest, 10) if text else widest,
        )  # fmt: skip
    for row in cells:
        t.add_row(*map(Text, row))  # Text: "run [module]" is no style tag
    return t


def _obey_header(rows: pd.DataFrame) -> str:
    return "obey " + "/".join(c.removeprefix("obey_") for c in obey_columns(rows))


def render_tables(rows: pd.DataFrame, pairs: pd.DataFrame) -> list[Table]:
    """The summary for a terminal: tables that fit 80 columns without cutting a number."""
    header, cells = display_rows(rows, compact=True)
    short = {"final mean [95% CI]": "mean [95% CI]"}  # the table's title says "final"
    header = ["obey" if h.startswith("obey ") else short.get(h, h) for h in header]
    out = []
    for title, columns in _TERMINAL_TABLES:
        keep = [header.index(c) for c in columns]
        if title == "final evaluation":
            title = f"qd summary: final evaluation (seed = unit; mean CI: {_ci_words(rows)})"
        elif columns[-1] == "obey":
            title += f"; obey {_obey_header(rows).removeprefix('obey ')}"
        out.append(_terminal_table(title, columns, [[row[i] for i in keep] for row in cells]))
    if len(pairs):
        header, cells = display_pairs(pairs)
        header[-1] = "P(X > Y) [95% CI]"
        out.append(_terminal_table(f"probability of improvement ({POI_CI})", header, cells))
    return out


def _ci_words(rows: pd.DataFrame) -> str:
    methods = sorted(set(rows["final_ci"])) if "final_ci" in rows else []
    words = {"t": "Student t", "bootstrap": "percentile bootstrap"}
    return ", ".join(words.get(m, m) for m in methods) or "-"


def against(rows: pd.DataFrame, pairs: pd.DataFrame, baseline: str) -> pd.DataFrame:
    """Each row evaluated where `baseline` (a row's label) is, beside it: its final
    mean with CI and P(row > baseline) with its interval (from `pairs`; NaN for the
    baseline itself). Columns: label, method, seeds, final_mean/lo/hi, poi/lo/hi."""
    labels = [_label(r) for _, r in rows.iterrows()]
    if baseline not in labels:
        raise QdError(f"--against: no row {baseline!r} (rows: {', '.join(labels)})")
    where = rows.iloc[labels.index(baseline)]["eval_map"]
    out = []
    for label, (_, r) in zip(labels, rows.iterrows(), strict=True):
        if r["eval_map"] != where:  # another map's scores are not comparable
            continue
        poi = lo = hi = math.nan
        for pr in pairs.itertuples():
            if (pr.x, pr.y) == (label, baseline):
                poi, lo, hi = pr.poi, pr.lo, pr.hi
            elif (pr.x, pr.y) == (baseline, label):  # P(Y > X) = 1 - P(X > Y)
                poi, lo, hi = 1.0 - pr.poi, 1.0 - pr.hi, 1.0 - pr.lo
        out.append({
            "label": label, "method": r["method"], "seeds": r["seeds"],
            "final_mean": r["final_mean"], "final_lo": r["final_lo"], "final_hi": r["final_hi"],
            "poi": poi, "poi_lo": lo, "poi_hi": hi,
        })  # fmt: skip
    return pd.DataFrame(out)


def against_figure(table: pd.DataFrame, baseline: str, eval_map: str) -> Drawn:
    """`against`'s table drawn: each row's final mean with its 95% CI, the baseline's mean
    as a line (stem `against-<baseline>`)."""
    seeds = ", ".join(str(s) for s in sorted(set(table["seeds"])))
    fig = plots.final_scores(
        table["label"].tolist(), table["final_mean"], table["final_lo"], table["final_hi"],
        baseline=baseline,
        title=f"Final score on {eval_map} (mean, 95% CI across seeds; {seeds} seeds)",
    )  # fmt: skip
    return Drawn(f"against-{baseline}", fig, table)


def render_against(table: pd.DataFrame, baseline: str, *, fmt: str = "markdown") -> str:
    """`against`'s table as Markdown (or CSV): run, method, seeds, final mean [95% CI],
    P(> baseline) [95% CI]."""
    if fmt == "csv":
        return table.to_csv(index=False)
    header = ["run", "method", "seeds", "final mean [95% CI]", f"P(> {baseline}) [95% CI]"]
    cells = [
        [r.label, r.method, str(r.seeds), _ci(r.final_mean, r.final_lo, r.final_hi, compact=True),
         "-" if math.isnan(r.poi) else _ci(r.poi, r.poi_lo, r.poi_hi, 2)]
        for r in table.itertuples()
    ]  # fmt: skip
    return _markdown(header, cells)


def render_csv(rows: pd.DataFrame, pairs: pd.DataFrame) -> str:
    """Machine-readable: the rows table, then (if any) a blank line and the pairs table."""
    text = rows.to_csv(index=False)
    if len(pairs):
        text += "\n" + pairs.to_csv(index=False)
    return text


def _markdown(header: list[str], cells: list[list[str]]) -> str:
    def line(values):
        return "| " + " | ".join(v.replace("|", "\\|") for v in values) + " |"

    return "\n".join([line(header), line(["---"] * len(header)), *map(line, cells)]) + "\n"


def render_markdown(rows: pd.DataFrame, pairs: pd.DataFrame) -> str:
    text = _markdown(*display_rows(rows))
    if len(pairs):
        text += "\n" + _markdown(*display_pairs(pairs))
    return text
