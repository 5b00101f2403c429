"""`python -m qdcli` = `qd`."""

from qdcli.cli.app import app

app(prog_name="qd")
