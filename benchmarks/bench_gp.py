"""GP benchmarks: symbolic regression, MetaPG's DAG search against DEAP's tree GP at the same
evaluation budget (the script and its ``# what is measured`` are in
``benchmarks/gp/symbolic_regression.py``). Run: ``python benchmarks/bench_gp.py`` or
``metapg bench gp``.
"""

from __future__ import annotations

from collections.abc import Sequence

from benchmarks.gp.symbolic_regression import main as run


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (``metapg bench gp`` passes its remaining arguments here).

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).
    """
    return run(argv)


if __name__ == "__main__":
    raise SystemExit(main())
