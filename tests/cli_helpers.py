"""Helpers of the command-line tests: the surrogate evaluator's flag and the one-line check."""

from __future__ import annotations

SURROGATE = ["--evaluator", "metapg_gp.scoring.surrogate:evaluate"]


def one_line_error(result: object, expected: str) -> None:
    assert result.exit_code == 2, (result.exit_code, result.output)  # type: ignore[attr-defined]
    lines = result.stderr.strip().splitlines()  # type: ignore[attr-defined]
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], lines
