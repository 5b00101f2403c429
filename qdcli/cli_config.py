"""`qd config ...` commands."""

import typer

config_app = typer.Typer(no_args_is_help=True, help="config commands.")


@config_app.command("placeholder", hidden=True)
def _placeholder() -> None:
    """Removed once real commands exist."""
