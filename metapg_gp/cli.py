"""The ``metapg`` command line (Typer). Bad input exits with one clear line, never a traceback."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from functools import wraps
from typing import Any, TypeVar

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="MetaPG: evolve actor-critic losses (policy and critic) from SAC.")
bench_app = typer.Typer(no_args_is_help=True, help="Speed benchmarks.")
app.add_typer(bench_app, name="bench")

F = TypeVar("F", bound=Callable[..., Any])


class UserError(Exception):
    """An error caused by the user's input: printed as one line, exit code 2."""


def user_errors(fn: F) -> F:
    """Turn ValueError/UserError/OSError raised by a command into one line on stderr."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (UserError, ValueError, OSError, KeyError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            typer.echo(f"error: {msg}", err=True)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


@app.command("zoo")
@user_errors
def zoo_cmd() -> None:
    """List the zoo of published losses."""
    from metapg_gp.zoo import DESCRIPTIONS, ZOO

    width = max(map(len, ZOO))
    for name in ZOO:
        graph = ZOO[name]()
        typer.echo(f"{name:<{width}}  {len(graph.active()):>2} active nodes  {DESCRIPTIONS[name]}")


@app.command("show")
@user_errors
def show_cmd(
    target: str = typer.Argument(..., help="A zoo name, a graph .json file, or a run directory."),
    latex: bool = typer.Option(False, "--latex", help="Print the losses as LaTeX."),
    diff: bool = typer.Option(False, "--diff", help="Show terms added/removed against SAC."),
    as_json: bool = typer.Option(False, "--json", help="Print the graph JSON."),
) -> None:
    """Print both losses of a graph, simplified (or a run directory's Pareto front)."""
    from pathlib import Path

    if Path(target).is_dir():
        from metapg_gp.report import show_run

        typer.echo(show_run(Path(target)))
        return
    from metapg_gp import formulas as fm
    from metapg_gp.zoo import get_loss

    graph = get_loss(target)
    if as_json:
        typer.echo(graph.to_json(indent=2))
        return
    for line in fm.formulas(graph, latex=latex).values():
        typer.echo(line)
    if diff:
        typer.echo(fm.format_diff(fm.diff(graph)))


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    app(args=list(sys.argv[1:] if argv is None else argv), prog_name="metapg")


if __name__ == "__main__":
    main()
