"""`python -m qdcli` = `qd`."""

from qdcli.cli import app

app(prog_name="qd")
