"""The `qd` command line: a thin Typer layer over the library."""
