"""The schedules of a run: the table that picks a config's loop (:data:`LOOPS`), and resuming
or opening a stored run with its own loop (docs/design.md "Asynchronous schedule", "Fidelity
ladder").

``generational`` is the paper's Algorithm 1 (:class:`~metapg_gp.search.evolve.Evolution`),
``async`` the steady-state NSGA-II (:class:`~metapg_gp.search.steady.AsyncEvolution`), an
``async`` config with a ``fidelity`` ladder runs successive halving inside it
(:class:`~metapg_gp.search.halving.LadderEvolution`), and ``random`` and ``regularized`` are
the baselines of :mod:`metapg_gp.search.baselines`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

from metapg_gp.search.backends import Backend
from metapg_gp.search.baselines import RandomSearch, RegularizedEvolution
from metapg_gp.search.config import EvolutionConfig
from metapg_gp.search.evolve import Callback, Evolution
from metapg_gp.search.halving import LadderEvolution
from metapg_gp.search.steady import AsyncEvolution
from metapg_gp.search.store import RunStore, StoreError

# ---------------------------------------------------------------------------- the table
LOOPS: Mapping[str, type[Evolution]] = MappingProxyType(
    {"generational": Evolution, "async": AsyncEvolution, "random": RandomSearch,
     "regularized": RegularizedEvolution})
"""The loop of each ``EvolutionConfig.schedule`` (the one place that chooses it)."""


def loop_class(config: EvolutionConfig) -> type[Evolution]:
    """The loop that runs ``config``: :class:`Evolution` (generational, the paper's
    Algorithm 1), :class:`AsyncEvolution`, or with a ``fidelity`` ladder (async only)
    :class:`LadderEvolution`."""
    return LadderEvolution if config.fidelity is not None else LOOPS[config.schedule]


def stored_config(store: RunStore) -> EvolutionConfig:
    """The config of the run in ``store`` (a ConfigError naming the store when it is bad)."""
    return EvolutionConfig.from_dict(store.config, where=f"{store.path} config")


def resume_run(store: RunStore, *, backend: Backend | None = None,
               callbacks: Sequence[Callback] = (), **changes: Any) -> Evolution:
    """Continue the run in ``store`` after its last finished generation, with its schedule.

    Args:
        store: The run's store.
        backend: Where evaluations run (default: serial).
        callbacks: Extra hooks.
        **changes: Config fields to change (``generations``, ``max_evaluations``).

    Raises:
        StoreError: for a merge of runs, or a checkpoint without its RNG state.
    """
    config = stored_config(store)
    if store.get_meta("merged_from"):
        raise StoreError(f"{store.run_dir} is a merge of runs; it cannot be resumed")
    evo = loop_class(config)(config.with_(**changes), store=store, backend=backend,
                             callbacks=callbacks)
    evo.restore()
    return evo


def open_run(store: RunStore) -> Evolution:
    """The state of the run in ``store`` for reading (reports, phases); nothing runs."""
    config = stored_config(store)
    evo = loop_class(config)(config, store=store)
    evo.restore(resumable=False)
    return evo


__all__ = ["LOOPS", "AsyncEvolution", "LadderEvolution", "loop_class", "open_run", "resume_run",
           "stored_config"]
