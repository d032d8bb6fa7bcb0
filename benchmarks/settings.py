"""One settings parser for every benchmark script (CleanRL's habit): an ``Args`` dataclass,
a docstring per field, parsed by ``tyro`` from the field types, so no script guesses a type.

A field ``train_episodes: int = 100`` is the flag ``--train-episodes INT``; a ``bool`` field
is ``--name`` / ``--no-name``; a ``tuple[int, ...]`` field takes several values
(``--seeds 0 1``) and a ``tuple[Literal[...], ...]`` field offers its choices.
:func:`flags` writes the settings back as flags, for the ``command:`` line a script prints and
for the subprocesses a script starts.
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
from collections.abc import Sequence
from typing import Any, TypeVar

import tyro

T = TypeVar("T")


def parse_settings(cls: type[T], argv: Sequence[str] | None, doc: str | None) -> T:
    """The settings ``cls`` (a dataclass) read from ``argv``.

    Args:
        cls: The script's settings dataclass; every field has a default.
        argv: Command-line arguments (None: ``sys.argv[1:]``).
        doc: The script's docstring; its first paragraph is the ``--help`` description.

    Raises:
        SystemExit: ``--help``, or a bad flag or value (tyro prints which and why).
    """
    description = " ".join((doc or "").strip().split("\n\n")[0].split())
    return tyro.cli(cls, args=None if argv is None else list(argv), description=description)


def pop_switch(argv: Sequence[str] | None, switch: str) -> tuple[list[str], bool]:
    """``argv`` without the internal ``switch`` (a flag a script passes only to its own
    subprocesses, so ``--help`` does not list it), and whether it was there.

    Args:
        argv: Command-line arguments (None: ``sys.argv[1:]``).
        switch: E.g. ``"--worker"``.
    """
    given = sys.argv[1:] if argv is None else list(argv)
    rest = [a for a in given if a != switch]
    return rest, len(rest) != len(given)


def flags(settings: Any) -> list[str]:
    """The flags that re-create ``settings``: ``--name value`` per field (the values of a tuple
    field one by one), ``--name`` / ``--no-name`` for a bool; empty strings are left out."""
    out: list[str] = []
    for key, value in dataclasses.asdict(settings).items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, (tuple, list)):
            out += [flag, *map(str, value)]
        elif value != "":
            out += [flag, str(value)]
    return out


def command(script: str, settings: Any) -> str:
    """``python benchmarks/SCRIPT.py FLAGS``: the command that re-runs a benchmark."""
    return f"python benchmarks/{script}.py {shlex.join(flags(settings))}"
