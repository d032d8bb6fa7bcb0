"""The command line as typed, for the notes of the tables a command writes."""

from __future__ import annotations

import shlex
import sys


def command_line() -> str:
    """``metapg ARGS`` with this process's arguments, shell-quoted: a written table names the
    command that re-creates it."""
    return "metapg " + shlex.join(sys.argv[1:])
