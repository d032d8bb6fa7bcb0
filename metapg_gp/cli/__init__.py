"""The ``metapg`` command line (Typer): the commands of :mod:`metapg_gp.cli.inspect`,
:mod:`~metapg_gp.cli.evolve`, :mod:`~metapg_gp.cli.train`, :mod:`~metapg_gp.cli.tune`,
:mod:`~metapg_gp.cli.bench` and :mod:`~metapg_gp.cli.reproduce` on one app, in the order
``metapg --help`` lists them. What the command modules share is :mod:`metapg_gp.cli.base`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

# ``app`` is the command line; the other names stay here for the command modules that still
# import them from the package (reproduce, transfer, tune) and are not otherwise used.
from metapg_gp.cli.base import (  # noqa: F401
    UserError,
    app,
    at_least,
    bench_app,
    fail,
    reproduce_app,
    user_errors,
)


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    app(args=list(sys.argv[1:] if argv is None else argv), prog_name="metapg")


# The commands, in the order ``metapg --help`` lists them; tune registers itself after train.
from metapg_gp.cli import bench, evolve, inspect, train  # noqa: E402,I001

for _name, _command in (
        ("zoo", inspect.zoo_cmd), ("show", inspect.show_cmd), ("envs", inspect.envs_cmd),
        ("evolve", evolve.evolve_cmd), ("resume", evolve.resume_cmd),
        ("validate", evolve.validate_cmd), ("test", evolve.meta_test_cmd),
        ("merge", evolve.merge_cmd), ("upgrade", evolve.upgrade_cmd), ("plot", inspect.plot_cmd),
        ("presets", inspect.presets_cmd), ("train", train.train_cmd)):
    app.command(_name)(_command)
for _name, _script, _doc in bench.BENCHMARKS:
    bench_app.command(_name, context_settings=bench.PASS_ARGS)(bench.forwarder(_script, _doc))

from metapg_gp.cli import reproduce, transfer, tune  # noqa: E402,F401,I001
