"""`qd maps ...` commands."""

import typer

maps_app = typer.Typer(no_args_is_help=True, help="maps commands.")


@maps_app.command("placeholder", hidden=True)
def _placeholder() -> None:
    """Removed once real commands exist."""

