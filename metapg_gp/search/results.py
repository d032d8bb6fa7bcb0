"""The results of a run, read from its store: the front members with their records from every
phase (meta-training, meta-validation, meta-testing; paper Sec. 4), for meta-testing, tables,
exports and plots.

The Pareto front is the set of non-dominated losses over every graph the run evaluated
(Alg. 1, "Output"). After ``metapg validate`` each member also carries meta-validation scores
(new seeds, Sec. 4) and the best performer / best generalizer are chosen on them, as the
paper does; ``metapg test`` adds meta-test scores on other envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from deap import tools

from metapg_gp.errors import ConfigError
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.records import EvalResult, finite_scores
from metapg_gp.search.config import EvolutionConfig
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.nsga import objective_values, with_instability
from metapg_gp.search.schedule import open_run
from metapg_gp.search.store import Member, RunStore, StoreError

ROLES = ("best-performer", "best-generalizer")


@dataclass
class MemberView:
    """One front member with its records from every phase.

    Args:
        index: Position in the front (as in ``pareto.json`` and ``metapg test --member``).
        key: Meta-training evaluation key.
        graph: The loss graph.
        train: Meta-training record.
        validation: Meta-validation record, if validated.
        tests: Meta-test records by env.
    """

    index: int
    key: str
    graph: LossGraph
    train: EvalResult
    validation: EvalResult | None = None
    tests: dict[str, EvalResult] = field(default_factory=dict)

    @property
    def fingerprint(self) -> str:
        return key_fingerprint(self.key)


class RunView:
    """Read-only view of a run directory for reports and phases.

    Args:
        store: The run's store.
    """

    def __init__(self, store: RunStore) -> None:
        from metapg_gp.genome.fingerprint import fingerprint
        from metapg_gp.zoo import get_loss

        self.store = store
        self.evo = open_run(store)
        self.config: EvolutionConfig = self.evo.config
        self.validation: dict[str, Any] | None = _checked_validation(store)
        self.tests: list[dict[str, Any]] = _checked_tests(store)
        self.warm_start = get_loss(self.config.warm_start)
        self._warm_digest = fingerprint(self.warm_start).digest or ""
        self.reference = self._reference()
        self.validated: list[MemberView] = []
        self._zoo: dict[str, str] | None = None  # fingerprint -> zoo name, on first use
        self.members = self._members()
        for m in self.members:
            for t in self.tests:
                rec = (self.phase_record(m.fingerprint, "test", t["env"], t["seeds"])
                       if t["key"] == m.key else None)
                if rec is not None:
                    m.tests[t["env"]] = rec

    def _members(self) -> list[MemberView]:
        """The meta-validated front if validated (Sec. 4), else the meta-training front."""
        if self.validation is None:
            return [MemberView(i, ind.key, ind, ind.record)
                    for i, ind in enumerate(self.evo.front)]
        front = tools.ParetoFront(similar=lambda a, b: a.key == b.key)
        validated = []
        for key in self.validation["members"]:
            stored = self.store.get_evaluation(key)
            rec = None if stored is None else self.phase_record(key_fingerprint(key), "validate")
            if stored is None or rec is None:
                continue
            ind = self.evo.individual(Member(graph_json=stored.graph_json, key=key))
            ind.validation = rec
            ind.fitness.values = objective_values(rec, self.config.objectives)
            validated.append(ind)
        front.update([ind for ind in validated if finite_scores(ind.validation, self.names)])
        self.validated = [MemberView(-1, ind.key, ind, ind.record, ind.validation)
                          for ind in validated]
        return [MemberView(i, ind.key, ind, ind.record, ind.validation)
                for i, ind in enumerate(front)]

    def _stored(self, fingerprint: str, phase: str, env: str | None,
                seeds: Sequence[int] | None) -> EvalResult | None:
        spec = self.config.eval_spec(phase=phase, env=env, seeds=seeds)
        stored = self.store.get_evaluation(spec.key(fingerprint))
        return None if stored is None else stored.record

    def phase_record(self, fingerprint: str, phase: str, env: str | None = None,
                     seeds: Sequence[int] | None = None) -> EvalResult | None:
        """The record of ``fingerprint`` in a phase, with its instability against the warm
        start's record of the same phase, env and seeds.

        Args:
            fingerprint: Gradient digest.
            phase: ``validate`` or ``test``.
            env: Env (default: the training env).
            seeds: Seeds (default: the validation seeds used).
        """
        if seeds is None:
            if self.validation is None:
                return None
            seeds = self.validation["seeds"]
        rec = self._stored(fingerprint, phase, env, seeds)
        if rec is None:
            return None
        return with_instability(rec, self._stored(self._warm_digest, phase, env, seeds))

    def _reference(self) -> MemberView | None:
        stored = self.store.get_evaluation(self.config.eval_spec().key(self._warm_digest))
        if stored is None:
            return None
        ref = MemberView(-1, stored.key, self.warm_start,
                         with_instability(stored.record, stored.record))
        ref.validation = self.phase_record(ref.fingerprint, "validate")
        return ref

    @property
    def names(self) -> tuple[str, ...]:
        return self.config.objective_names

    def scored(self, member: MemberView) -> EvalResult:
        """The record that ranks a member: meta-validation if present, else meta-training."""
        return member.validation if member.validation is not None else member.train

    def best(self, role: str) -> MemberView | None:
        """Best performer (first objective) or best generalizer (second objective)."""
        if role not in ROLES:
            raise ConfigError(f"unknown member {role!r}; expected {', '.join(ROLES)} or an "
                             "index into the front")
        i = ROLES.index(role) if len(self.names) > 1 else 0
        name, weight = self.config.objectives[i]
        usable = [m for m in self.members if finite_scores(self.scored(m), [name])]
        if not usable:
            return None
        return max(usable, key=lambda m: weight * self.scored(m).scores[name])

    def roles(self, member: MemberView) -> list[str]:
        return [r for r in ROLES if self.best(r) is member]

    def zoo_match(self, member: MemberView) -> str | None:
        """The zoo loss ``member`` is equivalent to (the same gradient fingerprint, docs/
        design.md "Fingerprints and the cache"), if any: a rediscovered published loss, or a
        member that is the warm start under inactive nodes."""
        if self._zoo is None:
            from metapg_gp.genome.fingerprint import fingerprint
            from metapg_gp.zoo import ZOO, get_loss

            self._zoo = {}
            for name in ZOO:
                digest = fingerprint(get_loss(name)).digest
                if digest is not None:
                    self._zoo.setdefault(digest, name)
        return self._zoo.get(member.fingerprint)

    def member(self, spec: str) -> MemberView:
        """A front member by role or index (``metapg test --member``)."""
        if spec.isdigit():
            i = int(spec)
            if i >= len(self.members):
                raise ConfigError(f"member index {i} out of range; the front has "
                                 f"{len(self.members)} members (0..{len(self.members) - 1})")
            return self.members[i]
        found = self.best(spec)
        if found is None:
            raise ConfigError("the front has no member with finite scores")
        return found


def _checked_validation(store: RunStore) -> dict[str, Any] | None:
    v = store.get_meta("validation")
    if v is None:
        return None
    if not (isinstance(v, dict) and isinstance(v.get("seeds"), list)
            and isinstance(v.get("members"), list)
            and all(isinstance(k, str) for k in v["members"])):
        raise StoreError(f"{store.path}: malformed meta-validation entry")
    return v


def _checked_tests(store: RunStore) -> list[dict[str, Any]]:
    tests = store.get_meta("tests", [])
    ok = isinstance(tests, list) and all(
        isinstance(t, dict) and isinstance(t.get("env"), str) and isinstance(t.get("key"), str)
        and isinstance(t.get("seeds"), list) for t in tests)
    if not ok:
        raise StoreError(f"{store.path}: malformed meta-test entries")
    return tests
