"""What every command module of ``metapg`` builds on: the Typer groups, one-line user errors
and the checks and help texts of options several commands take.

Bad input exits with one clear line on stderr and exit code 2, never a traceback: commands
raise the project's own errors (:class:`metapg_gp.errors.MetaPGError`), which
:func:`user_errors` prints; any other exception is a bug and keeps its traceback. Commands
import the library inside their bodies, so ``metapg --help`` starts fast.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from functools import wraps
from typing import Any, TypeVar

import typer
from typer.core import TyperGroup

from metapg_gp.errors import MetaPGError


class OneLineErrors(TyperGroup):
    """The ``metapg`` group: a usage error (an unknown command or option, a value of the wrong
    type) is one line on stderr with exit code 2, as the project's own errors are, instead of
    click's usage box."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             windows_expand_args: bool = True, **extra: Any) -> Any:
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                              standalone_mode=False, windows_expand_args=windows_expand_args,
                              **extra)
        except typer.Abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        except typer.TyperException as exc:  # typer's click errors: usage and the like
            code = int(getattr(exc, "exit_code", 2))
            if type(exc).__name__ == "NoArgsIsHelpError":  # the help, as click prints it
                typer.echo(exc.format_message())  # type: ignore[attr-defined]
                sys.exit(code)
            ctx = getattr(exc, "ctx", None)
            where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            text = " ".join(exc.format_message().split())  # type: ignore[attr-defined]
            typer.echo(f"error: {text}{where}", err=True)
            sys.exit(code)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(add_completion=False, no_args_is_help=True, cls=OneLineErrors,
                  help="MetaPG: evolve actor-critic losses (policy and critic) from SAC.")
bench_app = typer.Typer(no_args_is_help=True, help="Speed and search benchmarks.")
reproduce_app = typer.Typer(no_args_is_help=True,
                            help="Reproduce the paper's tables and figures with this code.")
app.add_typer(bench_app, name="bench")
app.add_typer(reproduce_app, name="reproduce")

F = TypeVar("F", bound=Callable[..., Any])


class UserError(MetaPGError):
    """An error caused by a command-line argument: printed as one line, exit code 2."""


def fail(message: str) -> UserError:
    """A :class:`UserError` to raise (``raise fail("...")``)."""
    return UserError(message)


def user_errors(fn: F) -> F:
    """Print the project's errors raised by a command as one line on stderr (exit code 2)."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except MetaPGError as exc:
            text = str(exc).strip().splitlines()
            typer.echo(f"error: {text[0] if text else type(exc).__name__}", err=True)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


BACKEND_HELP = "Where evaluations run: serial, process (local pool) or ray."
WORKERS_HELP = "Worker processes (process) or local Ray CPUs (default: all CPUs)."
ADDRESS_HELP = "Address of a Ray cluster to join (with --backend ray)."
THREADS_HELP = ("Torch threads per evaluation (default 1: more threads spin-wait and collapse "
                "on a busy machine; parallelism comes from --workers).")


def at_least(value: int | None, minimum: int, option: str) -> int | None:
    """``value`` if it is None or ``>= minimum``; else a one-line :class:`UserError`."""
    if value is not None and value < minimum:
        raise fail(f"{option} must be at least {minimum}, got {value}")
    return value


def positive(value: float | None, option: str) -> float | None:
    """``value`` if it is None or a finite number above 0; else a one-line :class:`UserError`."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise fail(f"{option} must be a positive number, got {value}")
    return value
