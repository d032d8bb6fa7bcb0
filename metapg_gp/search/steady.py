"""The asynchronous steady-state NSGA-II (``metapg evolve --schedule async``; docs/design.md
"Asynchronous schedule").

The paper's Algorithm 1 is generational: every generation waits for its slowest evaluation,
and on a cluster evaluations differ tenfold (a hurdle rejection takes seconds, a full
evaluation minutes), so workers idle at the barrier. Here no worker waits: whenever one
finishes, its result joins the population, ``selNSGA2`` trims the population back to its
size (rank and crowding), and the freed worker gets a new offspring: a binary tournament on
(rank, crowding distance) and the App. B mutation (the config's ``tournament``, ``mutation``
and ``selection`` apply as in the generational loop: with ``distinct`` a finished offspring
takes the place of a member with its fingerprint). Offspring the cache answers (or the
consistency check rejects) join at once without a worker.

With ``group`` > 1 a free worker gets up to that many new offspring at once, trained as one
lockstep (:func:`~metapg_gp.search.tasks.run_group`; their records are those of one by one),
all bred from the population as it stands; a promotion of the fidelity ladder goes alone.

A "generation" of the logbook is every ``population`` finished offspring; the first one
also holds the padded warm-start population, as the generational schedule's generation 0.
At each generation boundary the population, the offspring in flight (in submission order),
the front and the RNG state are checkpointed; a resumed run replays from there, finished
evaluations come back from the run store, so nothing finished is lost, and on the serial
backend (results in submission order) the resumed run equals an uninterrupted one.

The fidelity ladder (:mod:`metapg_gp.search.halving`) builds on this schedule through its
hooks: what a free worker gets (:meth:`AsyncEvolution._next_job`), how a finished result
joins (:meth:`AsyncEvolution._join`), how the population is ranked and selected, and the
evaluation spec and rung of a key.
"""

from __future__ import annotations

from typing import Any

from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.cache import Outcome, Pending
from metapg_gp.search.evolve import Evolution
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.loop import as_individual
from metapg_gp.search.nsga import assign_rank_crowding
from metapg_gp.search.store import Member
from metapg_gp.search.tasks import EvalSpec, EvalTask, batches, crashed, run_group, run_task


def _crashed(item: EvalTask | list[EvalTask], exc: BaseException) -> Any:
    """The stand-in record(s) of a task or group whose worker died."""
    return [crashed(t, exc) for t in item] if isinstance(item, list) else crashed(item, exc)


def run_job(item: EvalTask | list[EvalTask]) -> Any:
    """A worker's job (a module function, so process and Ray workers can unpickle it): one
    task's record, or a group's records (a list)."""
    return run_group(item) if isinstance(item, list) else run_task(item)


class AsyncEvolution(Evolution):
    """Steady-state NSGA-II over the same config, store, backends and callbacks."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.completed = 0  # finished offspring, warm-start population excluded
        # ticket -> the offspring of one task, in order (a group holds several)
        self._inflight: dict[int, list[tuple[Any, Pending]]] = {}
        self._ready: list[tuple[int, Any, Outcome]] = []  # known on resume, in ticket order
        self._order: list[int] = []  # in-flight tickets in submission order
        self._pool: Any = None
        self._to_resubmit: list[Member] = []
        self._finishing: list[tuple[Any, Outcome]] = []  # a group's members yet to join
        self._group = self.config.group

    # --------------------------------------------------------------------- template
    def _begin(self) -> None:
        custom = self.evaluation.evaluate is not run_task  # a test's task function: no groups
        self._group = self.config.group if not custom and batches(self.config.evaluator) else 1
        self._pool = self.backend.pool(self.evaluation.evaluate if custom else run_job,
                                       on_error=_crashed)
        super()._begin()

    def step(self) -> None:
        """Fill the free workers, then take the next finished offspring (nothing is in
        flight only when the budget was met by cache answers)."""
        self._fill()
        if self._order:
            self._finish_next()

    def _wind_down(self) -> None:
        """Let the offspring in flight finish (their results join the population)."""
        while self._order:
            self._finish_next()

    @property
    def workers(self) -> int:
        return self.backend.workers_count

    @property
    def filling(self) -> int:
        """The generation whose offspring are being produced now."""
        return self.completed // self.config.population

    def done(self) -> bool:
        c = self.config
        return (self._stop or (c.generations is not None and self.filling > c.generations)
                or (c.max_evaluations is not None and self.evaluations + self._counts.evals
                    >= c.max_evaluations)
                or self._over_cpu())

    def _initialize(self) -> None:
        """The padded warm-start population, evaluated and ranked (the first generation's
        part of it)."""
        self.population = self._warm_population()
        self.evaluate(self.population)
        self._rank(self.population)

    # --------------------------------------------------------------------- hooks
    def _rank(self, individuals: list[Any]) -> None:
        """Set the rank and crowding distance the tournaments read (Deb et al. 2002)."""
        assign_rank_crowding(individuals)

    def _select(self, pool: list[Any]) -> list[Any]:
        """Environmental selection: the loop's ``select`` (``selNSGA2``) down to the
        population size, ranked."""
        chosen = self.loop.select(pool, self.config.population)
        self._rank(chosen)
        return chosen

    def _next_job(self) -> tuple[Any, EvalSpec | None]:
        """What a free worker evaluates: a new offspring (binary tournament and mutation, or
        with the config's ``crossover`` share the crossover of two tournament parents), with
        the run's own spec (None)."""
        self._known_digests = {key_fingerprint(ind.key) for ind in self.population} | {
            key_fingerprint(p.key) for job in self._inflight.values() for _, p in job}
        loop = self.loop
        if loop.cxpb and loop.rng.random() < loop.cxpb:  # same rule as NSGA2Loop.vary
            receiver, donor = loop.parents(self.population, 2)
            return loop.crossover(receiver, donor), None  # type: ignore[misc]
        parent = loop.parents(self.population, 1)[0]
        return self._mutate(parent), None

    def _spec_of(self, key: str) -> EvalSpec | None:
        """The spec that evaluates a checkpointed member with ``key`` (None: the run's)."""
        return None

    def _commit(self, pending: Pending, record: EvalResult) -> Outcome:
        """Store a finished evaluation (:meth:`CachedEvaluation.commit`)."""
        return self.evaluation.commit(pending, record)

    def _join(self, child: Any, outcome: Outcome) -> None:
        """A finished offspring joins the front (when usable) and the population, which
        ``selNSGA2`` trims back to its size."""
        if self.usable(child):
            self.front.update([child])
        self.population = self._select(self.loop.pool(self.population, [child]))

    # --------------------------------------------------------------------- offspring
    def _fill(self) -> None:
        """Give every free worker a job (up to ``group`` new offspring); cache answers and
        rejections join at once."""
        while len(self._order) < self.workers and not self.done():
            job: list[tuple[Any, Pending]] = []
            while len(job) < self._group and not self.done():
                child, spec = self._next_job()
                if spec is not None and job:
                    break  # a promotion goes alone (it is offered again to the next worker)
                prepared = self.evaluation.prepare(child, generation=self.filling, spec=spec)
                if not isinstance(prepared, Pending):
                    # the group so far goes first: it is in flight when this one joins (a
                    # checkpoint then holds it), and no later offspring joins it
                    self._submit(job)
                    job = []
                    self._complete(child, prepared)
                    if len(self._order) >= self.workers:
                        break
                    continue
                child.key = prepared.key
                job.append((child, prepared))
                if spec is not None or len(job) + self._flying() >= self._room():
                    break
            self._submit(job)

    def _submit(self, job: list[tuple[Any, Pending]]) -> None:
        """Send one job (a task, or a group of tasks) to a worker; nothing when empty."""
        if job:
            tasks = [p.task for _, p in job]
            ticket = self._pool.submit(tasks[0] if len(tasks) == 1 else tasks)
            self._inflight[ticket] = job
            self._order.append(ticket)

    def _flying(self) -> int:
        """Offspring in flight."""
        return sum(len(job) for job in self._inflight.values())

    def _room(self) -> float:
        """Trainings the evaluation budget still allows (inf: no such budget)."""
        c = self.config
        if c.max_evaluations is None:
            return float("inf")
        return c.max_evaluations - self.evaluations - self._counts.evals

    def _finish_next(self) -> None:
        if self._ready and self._ready[0][0] == self._order[0]:
            ticket, child, outcome = self._ready.pop(0)
            self._order.remove(ticket)
            self._complete(child, outcome)
            return
        ticket, result = self._pool.next_done()
        job = self._inflight.pop(ticket)
        records = result if isinstance(result, list) else [result]
        outcomes = [self._commit(p, r) for (_, p), r in zip(job, records, strict=True)]
        self._order.remove(ticket)
        # a group's members join one by one; those still to join count as in flight
        self._finishing = [(child, o) for (child, _), o in zip(job, outcomes, strict=True)]
        while self._finishing:
            self._complete(*self._finishing.pop(0))

    def _complete(self, child: Any, outcome: Outcome) -> None:
        """A finished offspring joins (:meth:`_join`); a generation ends every
        ``population`` offspring."""
        self._assign(child, outcome.key, outcome.record)
        self._counts.add(outcome, self._rung(outcome))
        self.evaluation.count(outcome)
        self._on_item(outcome)
        self._join(child, outcome)
        self.completed += 1
        if self.completed % self.config.population == 0:
            self.generation = self.completed // self.config.population - 1
            self.offspring = [c for c, _ in self._finishing]
            self.offspring += [c for t in self._order if t in self._inflight
                               for c, _ in self._inflight[t]]
            self.offspring += [c for _, c, _ in self._ready]
            self._end_generation()

    def _scored(self) -> list[Any]:
        return list(self.population)  # offspring in flight have no fitness yet

    @property
    def final_population(self) -> list[Any]:
        """The population (offspring in flight have no fitness yet)."""
        return list(self.population)

    # --------------------------------------------------------------------- resume
    def _restored(self, g: int) -> None:
        """The offspring that were in flight at checkpoint ``g`` (role ``offspring``), to be
        resubmitted in their order by :meth:`_continue`."""
        self._rank(self.population)
        self.completed = (g + 1) * self.config.population
        self._to_resubmit = self.store.members(g, "offspring")

    def _continue(self) -> None:
        """The checkpoint's offspring in flight, in order: those the store now answers are
        ready at once (returned before any later result); the others run again."""
        for member in self._to_resubmit:
            child = as_individual(self.Individual, LossGraph.from_json(member.graph_json))
            prepared = self.evaluation.prepare(child, generation=self.filling,
                                               spec=self._spec_of(member.key))
            if isinstance(prepared, Pending):
                child.key = prepared.key
                ticket = self._pool.submit(prepared.task)
                self._inflight[ticket] = [(child, prepared)]
            else:
                ticket = -(len(self._order) + 1)  # known already: no worker needed
                self._ready.append((ticket, child, prepared))
            self._order.append(ticket)
        self._to_resubmit = []


__all__ = ["AsyncEvolution"]
