"""The command line starts light: help, --version and a wrong config answer before
numba, pandas, pyarrow, scipy, matplotlib or the engine are imported."""

from __future__ import annotations

import json
import subprocess
import sys

HEAVY = ("numba", "pandas", "pyarrow", "scipy", "matplotlib", "vizdoom", "tensorboardX")

# Each command line in turn, in one fresh interpreter: after each, which heavy module is
# loaded (one that an earlier command loaded would show after every later one too).
PROBE = """
import contextlib, io, json, sys
from qdcli.cli.app import app
results = []
for argv in json.loads(sys.argv[1]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        try:
            app(argv, prog_name="qd")
        except SystemExit as end:
            code = end.code
    heavy = sorted(m for m in {heavy!r} if m in sys.modules)
    results.append({{"code": code, "heavy": heavy, "out": out.getvalue()}})
print(json.dumps(results))
"""


def run_probe(*argvs: list[str]) -> list[dict]:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), json.dumps(argvs)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_help_and_version_import_nothing_heavy():
    argvs = [["--version"], ["-h"], ["train", "-h"], ["experiment", "run", "-h"],
             ["maps", "-h"], ["config", "show", "-h"], ["evaluate", "-h"]]  # fmt: skip
    for argv, result in zip(argvs, run_probe(*argvs), strict=True):
        assert (result["code"], result["heavy"]) == (0, []), (argv, result)
        assert "<bool>" not in result["out"], argv  # a flag takes no value


def test_a_wrong_config_is_one_line_before_the_heavy_imports(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "quick"\n[agent]\ngamma = 7\n')
    argvs = [
        ["train", "--config", str(bad), "--dry-run"],
        ["train", "--config", "quick", "--set", "agent.gama=1", "--dry-run"],
        ["experiment", "run", str(bad), "--dry-run"],
    ]
    for argv, result, problem in zip(
        argvs, run_probe(*argvs), ("agent.gamma", "agent.gama", "agent.gamma"), strict=True
    ):
        assert (result["code"], result["heavy"]) == (2, []), (argv, result)
        lines = result["out"].strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("qd: error: ") and problem in lines[0]
