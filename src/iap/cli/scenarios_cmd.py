"""`iap scenarios`: list the built-in scenarios; `--export NAME` writes its TOML."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from iap.cli.console import new_console
from iap.cli.errors import OptionError
from iap.scenario.loader import builtin_names, builtin_text, load_scenario


def scenarios(
    export: str | None = typer.Option(None, "--export", help="Write this scenario's TOML."),
    to: Path | None = typer.Option(None, "--to", help="File for --export (default NAME.toml)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --to file."),
) -> None:
    """List the built-in scenarios, or export one as a TOML file to edit."""
    console = new_console()
    if export:
        text = builtin_text(export)
        path = to or Path(f"{export}.toml")
        if path.is_dir():
            raise OptionError("--to", "a file to write (it is a folder)", str(path))
        if path.exists() and not force:  # maybe edited: never overwritten silently
            raise OptionError("--to", "a file that does not exist yet (or --force)", str(path))
        path.write_text(text)
        console.print(f"wrote {path}")
        return
    table = Table("name", "sub-UAVs", "duration (s)", "controller", "description")
    for name in builtin_names():
        sc = load_scenario(name)
        table.add_row(
            name, str(len(sc.sub_uav)), f"{sc.duration_s:g}", sc.controller.kind, sc.description
        )
    console.print(table)
