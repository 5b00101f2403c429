"""SIGTERM and SIGHUP stop a run like Ctrl-C, with the resume hint (cli/launch.py)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
import typer

from qdcli.cli import launch
from qdcli.config import load_config
from qdcli.run.planning.plan import plan_training


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_stop_signal_prints_the_resume_hint(monkeypatch, capsys, sig, code):
    def execute(*args, **kwargs):
        os.kill(os.getpid(), sig)  # delivered to this, the main thread, at once
        raise AssertionError("the signal did not stop the run")

    monkeypatch.setattr(launch, "check", lambda *a, **k: None)
    monkeypatch.setattr(launch, "execute", execute)
    plan = plan_training(load_config("quick"), "train", Path("results/r"), (0,))
    before = signal.getsignal(sig)
    with pytest.raises(typer.Exit) as err:
        launch.run_with_display(plan, resume=False, workers=1, backend="local", address=None,
                                resume_hint="qd train --resume --name r")  # fmt: skip
    assert err.value.exit_code == code
    out = capsys.readouterr()
    name = signal.Signals(sig).name
    assert f"stopped by {name}: results/r keeps its finished seeds and checkpoints; " \
           "continue with: qd train --resume --name r" in out.err  # fmt: skip
    assert signal.getsignal(sig) == before
