"""The command line starts light: help, --version and a wrong config answer before
numba, pandas, pyarrow, scipy, matplotlib or the engine are imported."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numba", "pandas", "pyarrow", "scipy", "matplotlib", "vizdoom", "tensorboardX")

PROBE = """
import json, sys
from qdcli.cli.app import app
try:
    app(sys.argv[1:], prog_name="qd")
except SystemExit as end:
    code = end.code
heavy = sorted(m for m in {heavy!r} if m in sys.modules)
print(json.dumps({{"code": code, "heavy": heavy}}), file=sys.stderr)
"""


def run_probe(*args: str) -> tuple[dict, str]:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    *lines, last = proc.stderr.strip().splitlines()
    return json.loads(last), proc.stdout + "\n".join(lines)


@pytest.mark.parametrize(
    "args",
    [
        ("--version",),
        ("-h",),
        ("train", "-h"),
        ("experiment", "run", "-h"),
        ("maps", "-h"),
        ("config", "show", "-h"),
        ("evaluate", "-h"),
    ],  # fmt: skip
)
def test_help_and_version_import_nothing_heavy(args):
    result, out = run_probe(*args)
    assert result == {"code": 0, "heavy": []}, out
    assert "<bool>" not in out  # a flag takes no value


def test_a_wrong_config_is_one_line_before_the_heavy_imports(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "quick"\n[agent]\ngamma = 7\n')
    result, out = run_probe("train", "--config", str(bad), "--dry-run")
    assert result == {"code": 2, "heavy": []}, out
    assert out.strip().startswith("qd: error: ") and "agent.gamma" in out
    result, out = run_probe("train", "--config", "quick", "--set", "agent.gama=1", "--dry-run")
    assert result == {"code": 2, "heavy": []} and "agent.gama" in out, out
    result, out = run_probe("experiment", "run", str(bad), "--dry-run")
    assert result == {"code": 2, "heavy": []} and "agent.gamma" in out, out
