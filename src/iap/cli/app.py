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
    export_cmd,
    gcs_send_cmd,
    px4_bridge_cmd,
    px4_endpoint_cmd,
    run_cmd,
    scenarios_cmd,
    schema_cmd,
)
from iap.cli.console import install_log_handler
from iap.errors import IapError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Integrated aerial platforms: simulate, check and report (Shi & Yu 2022).",
)
_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"iap {version('iap')}")
        raise typer.Exit(0)


@app.callback()
def _main(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
):
    """Exit codes: 0 finished (converged or not), 1 diverged, lost control or error (and
    `iap check` when U is not producible or the platform cannot hover), 2 bad input or
    usage, 130 interrupted (Ctrl-C; summary.json has status "interrupted")."""
    _state["debug"] = debug


app.command("run")(run_cmd.run)
app.command("scenarios")(scenarios_cmd.scenarios)
app.command("check")(check_cmd.check)
app.command("schema")(schema_cmd.schema)
app.command("bus")(bus_cmd.bus)
app.command("compare")(compare_cmd.compare)
app.command("campaign")(campaign_cmd.campaign)
app.command("px4-bridge")(px4_bridge_cmd.px4_bridge)
app.command("px4-endpoint")(px4_endpoint_cmd.px4_endpoint)
app.command("gcs-send")(gcs_send_cmd.gcs_send)
app.command("export-solver")(export_cmd.export_solver)
app.add_typer(bench_cmd.app, name="bench")


#: Exit codes (README "Exit codes").
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    install_log_handler()  # the library's notes (solver builds, compiles) on stderr
    try:
        # without standalone mode, click returns a command's typer.Exit code (not raised)
        code = app(args, standalone_mode=False)
        if isinstance(code, int) and not isinstance(code, bool):
            return code
    except IapError as err:
        if debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (typer.Exit, SystemExit) as ex:  # --help, --version and commands' own codes
        code = getattr(ex, "exit_code", getattr(ex, "code", 0))
        return int(code or 0)
    except (KeyboardInterrupt, typer.Abort):
        print("error: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except typer.TyperException as err:  # usage: bad value, unknown option or command
        if debug:
            raise
        message = err.format_message() if hasattr(err, "format_message") else str(err)
        print(f"error: {' '.join(message.split())}", file=sys.stderr)
        return int(getattr(err, "exit_code", EXIT_BAD_INPUT) or EXIT_BAD_INPUT)
    except OSError as err:
        if debug:
            raise
        if err.filename is None:  # not about a path the user gave: unexpected
            print(f"error: {type(err).__name__}: {' '.join(str(err).split())}", file=sys.stderr)
            return EXIT_FAILED
        # a path that cannot be read, written or created (--to, --json, ...)
        extra = f" -> {err.filename2}" if getattr(err, "filename2", None) else ""
        reason = err.strerror or type(err).__name__
        print(f"error: {err.filename}{extra}: {reason}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # the unexpected
        if debug:
            raise
        print(
            f"error: {type(err).__name__}: {err} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
