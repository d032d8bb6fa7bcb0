"""The evaluation cache of a run (paper Sec. 3.3 "Hashing", App. B): which evaluations a batch
of graphs needs, which the run store already answers, and committing each as it finishes.

The cache key is (fingerprint, env, seeds, budget, evaluator signature): see
:class:`~metapg_gp.search.tasks.EvalSpec`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from metapg_gp.genome.fingerprint import Fingerprint, fingerprint
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.keys import graph_hash, key_fingerprint
from metapg_gp.search.store import RunStore
from metapg_gp.search.tasks import EvalSpec, EvalTask, batches, crashed, run_group, run_task


@dataclass(frozen=True)
class Pending:
    """An evaluation to run: its key, graph, spec, backend task and generation."""

    key: str
    graph: LossGraph
    spec: EvalSpec
    task: EvalTask
    generation: int


@dataclass(frozen=True)
class Outcome:
    """An individual's record and where it came from.

    Args:
        key: Its evaluation key.
        record: The record.
        source: ``evaluated`` (trained in this batch's generation, possibly before a crash),
            ``cache`` (an earlier generation, an earlier duplicate, another store) or
            ``invalid`` (rejected by the consistency check or the fingerprint; no training).
    """

    key: str
    record: EvalResult
    source: str


class CachedEvaluation:
    """Eval with the fingerprint cache (paper Sec. 3.3 "Hashing", App. B).

    Each graph is checked for consistency and fingerprinted in the driver; an invalid one gets
    a failure record without training; a key already in the store (or in a ``cache_from``
    store) reuses its record; the rest run through ``map(evaluate, tasks)`` and are committed
    one by one as they finish. Whether an individual counts as an evaluation or a cache hit
    depends only on the stored rows and the batch order, never on timing, so a resumed run
    logs the same counts as an uninterrupted one.

    Args:
        spec: Env, seeds, budget, evaluator and phase.
        store: The run store.
        map: ``toolbox.map``-compatible callable with ``on_result``/``on_error``.
        evaluate: The task function ``map`` runs (default:
            :func:`~metapg_gp.search.tasks.run_task`).
        cache_from: Run directories whose stores are read for hits.
        group: Evaluations of one spec sent to a worker together, trained as one lockstep
            (:func:`~metapg_gp.search.tasks.run_group`; 1: one by one). The records are
            those of one by one, so the store and the counts do not depend on it.
        workers: The backend's workers: a batch is split so that each gets work (groups of
            at most ``ceil(pending / workers)``).
    """

    def __init__(self, spec: EvalSpec, *, store: RunStore, map: Callable[..., Any],
                 evaluate: Callable[[EvalTask], EvalResult] = run_task,
                 cache_from: Sequence[str] = (), group: int = 1, workers: int = 1) -> None:
        if group < 1:
            raise ValueError(f"group must be at least 1, got {group}")
        self.spec, self.store, self.map, self.evaluate = spec, store, map, evaluate
        self.group, self.workers = group, max(1, workers)
        self._cache_dirs = list(cache_from)
        self._caches: list[RunStore] | None = None
        self._generation: int | None = None
        self._counted: set[str] = set()  # keys counted as evaluations in this generation
        self._fingerprints: dict[tuple[str, tuple[Any, ...]], Fingerprint] = {}

    def fingerprint(self, graph: LossGraph) -> Fingerprint:
        """The graph's fingerprint, computed once per distinct graph in this run's driver."""
        key = (graph.language, graph.nodes)
        fp = self._fingerprints.get(key)
        if fp is None:
            if len(self._fingerprints) > 100_000:
                self._fingerprints.clear()
            fp = self._fingerprints[key] = fingerprint(graph)
        return fp

    @property
    def cache_from(self) -> list[RunStore]:
        """The other stores, opened on first use (a report never needs them)."""
        if self._caches is None:
            self._caches = [RunStore.open(d, readonly=True) for d in self._cache_dirs]
        return self._caches

    def _put(self, key: str, record: EvalResult, graph_json: str, generation: int,
             source: str, spec: EvalSpec | None = None) -> None:
        s = spec or self.spec
        record.extra.update(s.labels)
        self.store.put_evaluation(key, record, graph_json=graph_json, env=s.env, seeds=s.seeds,
                                  budget=s.budget, evaluator=s.signature, phase=s.phase,
                                  generation=generation, source=source)

    def _lookup(self, key: str, generation: int, spec: EvalSpec) -> Outcome | None:
        stored = self.store.get_evaluation(key)
        if stored is not None:
            # trained for this generation (before a crash) and not yet counted in it
            fresh = (stored.source == "evaluated" and stored.phase == spec.phase
                     and stored.generation == generation and key not in self._counted)
            return Outcome(key, stored.record, "evaluated" if fresh else "cache")
        for other in self.cache_from:
            found = other.get_evaluation(key)
            if found is not None:
                self._put(key, found.record, found.graph_json, generation, "imported", spec)
                return Outcome(key, found.record, "cache")
        return None

    def start_generation(self, generation: int) -> None:
        """Evaluations are counted once per generation (see :meth:`_lookup`)."""
        if generation != self._generation:
            self._generation, self._counted = generation, set()

    def prepare(self, graph: LossGraph, *, generation: int,
                spec: EvalSpec | None = None) -> Outcome | Pending:
        """The outcome of ``graph`` if known without training (invalid, or a record in a
        store), else the :class:`Pending` evaluation to run.

        Args:
            graph: A loss graph.
            generation: The generation it belongs to.
            spec: Its evaluation (default: this cache's spec).
        """
        self.start_generation(generation)
        s = spec or self.spec
        fp = self.fingerprint(graph)  # consistency check first, then the gradient hash
        if not fp.valid or fp.digest is None:
            gj = graph.to_json()
            key = "invalid:" + graph_hash(gj)
            rec = EvalResult.failure(fp.status, fp.reason or "", env=s.env,
                                     seeds=list(s.seeds), budget=s.budget, kappa=s.kappa)
            self._put(key, rec, gj, generation, "invalid", s)
            return Outcome(key, rec, "invalid")
        key = s.key(fp.digest)
        hit = self._lookup(key, generation, s)
        if hit is not None:
            return hit
        return Pending(key=key, graph=graph, spec=s,
                       task=s.task(graph.to_json(), fp.digest, self.store.checkpoint_path(key)),
                       generation=generation)

    def commit(self, pending: Pending, record: EvalResult) -> Outcome:
        """Store the finished evaluation of ``pending`` now; its outcome (``evaluated``)."""
        record.fingerprint = record.fingerprint or key_fingerprint(pending.key)
        self._put(pending.key, record, pending.graph.to_json(), pending.generation,
                  "evaluated", pending.spec)
        return Outcome(pending.key, record, "evaluated")

    def groups(self, pending: Sequence[Pending]) -> list[list[int]]:
        """Positions of ``pending`` in groups of one spec, in order (a spec change closes a
        group), of at most :attr:`group` and at most ``ceil(len(pending) / workers)``."""
        size = max(1, min(self.group, -(-len(pending) // self.workers)))
        out: list[list[int]] = []
        tail = None
        for i, p in enumerate(pending):
            spec_tail = p.spec.key("")
            if out and spec_tail == tail and len(out[-1]) < size:
                out[-1].append(i)
            else:
                out.append([i])
            tail = spec_tail
        return out

    def count(self, outcome: Outcome) -> None:
        """Note that ``outcome`` counted as an evaluation of the current generation."""
        if outcome.source == "evaluated":
            self._counted.add(outcome.key)

    def __call__(self, graphs: Sequence[LossGraph], *, generation: int = 0,
                 on_item: Callable[[Outcome], None] | None = None,
                 count: bool = True, specs: Sequence[EvalSpec] | None = None) -> list[Outcome]:
        """Outcomes of ``graphs`` in order (one batch through ``map``).

        Args:
            graphs: Loss graphs.
            generation: The generation the batch belongs to (0 in the phases).
            on_item: Called once per graph when its outcome is known.
            count: Whether this batch's evaluations count in the generation (False for a
                look-up such as the warm-start reference, which a later batch counts).
            specs: One spec per graph (default: this cache's spec for all), so cells of
                different settings (a reproduction's rows) run in one batch.
        """
        specs = list(specs) if specs is not None else [self.spec] * len(graphs)
        out: list[Outcome | None] = [None] * len(graphs)
        first: dict[str, int] = {}
        dups: list[tuple[int, int]] = []
        pending: list[tuple[int, Pending]] = []

        def known(pos: int, outcome: Outcome) -> None:
            out[pos] = outcome
            if count:
                self.count(outcome)
            if on_item is not None:
                on_item(outcome)

        for pos, (graph, s) in enumerate(zip(graphs, specs, strict=True)):
            fp = self.fingerprint(graph)
            key = s.key(fp.digest) if fp.valid and fp.digest is not None else None
            if key is not None and key in first:
                dups.append((pos, first[key]))
                continue
            if key is not None:
                first[key] = pos
            prepared = self.prepare(graph, generation=generation, spec=s)
            if isinstance(prepared, Pending):
                pending.append((pos, prepared))
            else:
                known(pos, prepared)

        def finished(i: int, record: EvalResult) -> None:
            pos, p = pending[i]
            known(pos, self.commit(p, record))

        if pending and self.group > 1 and self.evaluate is run_task \
                and batches(self.spec.evaluator):
            groups = self.groups([p for _, p in pending])

            def finished_group(j: int, records: list[EvalResult]) -> None:
                for i, record in zip(groups[j], records, strict=True):
                    finished(i, record)

            self.map(run_group, [[pending[i][1].task for i in g] for g in groups],
                     on_result=finished_group,
                     on_error=lambda tasks, exc: [crashed(t, exc) for t in tasks])
        elif pending:
            self.map(self.evaluate, [p.task for _, p in pending], on_result=finished,
                     on_error=crashed)
        for pos, src in dups:
            known(pos, Outcome(out[src].key, out[src].record, "cache"))  # type: ignore[union-attr]
        return out  # type: ignore[return-value]
