"""The `iap` command line. One module per subcommand; errors print as one line.

Bad input gives ``error: <what, where, expected, got>`` and exit code 2; ``--debug``
shows the traceback instead.
"""

from __future__ import annotations

import sys

import typer

from iap.cli import (
    bench_cmd,
    bus_cmd,
    campaign_cmd,
    check_cmd,
    compare_cmd,
    px4_cmd,
    run_cmd,
    scenarios_cmd,
    schema_cmd,
)
from iap.errors import IapError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Integrated aerial platforms: simulate, check and report (Shi & Yu 2022).",
)
_state = {"debug": False}


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")):
    _state["debug"] = debug


app.command("run")(run_cmd.run)
app.command("scenarios")(scenarios_cmd.scenarios)
app.command("check")(check_cmd.check)
app.command("schema")(schema_cmd.schema)
app.command("bus")(bus_cmd.bus)
app.command("compare")(compare_cmd.compare)
app.command("campaign")(campaign_cmd.campaign)
app.command("px4-bridge")(px4_cmd.px4_bridge)
app.command("px4-endpoint")(px4_cmd.px4_endpoint)
app.command("gcs-send")(px4_cmd.gcs_send)
app.add_typer(bench_cmd.app, name="bench")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        app(args, standalone_mode=False)
    except IapError as err:
        if debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (typer.Exit, SystemExit) as ex:  # --help and friends
        code = getattr(ex, "exit_code", getattr(ex, "code", 0))
        return int(code or 0)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # click usage errors and the unexpected
        import click

        if isinstance(err, click.ClickException):
            err.show()
            return err.exit_code
        if isinstance(err, click.exceptions.Abort):
            return 130
        if debug:
            raise
        print(
            f"error: {type(err).__name__}: {err} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
