"""`iap bench mpc`: the MPC benchmark (gmpc against do-mpc and a naive acados OCP)."""

from __future__ import annotations

import typer

from iap.errors import IapError

app = typer.Typer(no_args_is_help=True, help="Benchmarks (speed goes here, never in tests).")


def _ints(text: str, field: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise IapError(
            f"option '{field}': expected integers separated by commas, got {text!r}"
        ) from None
    if not values or min(values) < 2:
        raise IapError(f"option '{field}': expected horizons >= 2, got {text!r}")
    return values


@app.command("mpc")
def mpc(
    horizons: str = typer.Option("20,40", "--horizons", help="Horizons N, comma-separated."),
    duration: float = typer.Option(10.0, "--duration", help="Simulated seconds per run."),
    solvers: str = typer.Option(
        "gmpc,acados-naive,do-mpc", "--solvers", help="Which solvers, comma-separated."
    ),
) -> None:
    """Solve paper-flight's OCP (with an obstacle) along one closed loop with each solver;
    print median / p99 / max solve time, failures and closed-loop cost against IPOPT
    converged, then one JSON line. Runs on one pinned core. do-mpc needs the `bench`
    extra: pip install -e '.[bench]'."""
    from iap.bench.mpc import SOLVERS, main

    names = tuple(s.strip() for s in solvers.split(",") if s.strip())
    unknown = [n for n in names if n not in SOLVERS]
    if unknown or not names:
        raise IapError(f"option '--solvers': expected some of {','.join(SOLVERS)}, got {solvers!r}")
    if duration <= 0:
        raise IapError(
            f"option '--duration': expected a positive number of seconds, got {duration}"
        )
    n_values = _ints(horizons, "--horizons")
    if "do-mpc" in names:
        import warnings

        try:
            with warnings.catch_warnings():  # do-mpc warns about its optional extras
                warnings.simplefilter("ignore")
                import do_mpc  # noqa: F401
        except ImportError:
            raise IapError(
                "option '--solvers': do-mpc is not installed; pip install -e '.[bench]' "
                "or leave it out (--solvers gmpc,acados-naive)"
            ) from None
    main(n_values, duration, names, log=lambda m: typer.echo(m, err=True))
