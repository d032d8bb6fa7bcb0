"""The fidelity ladder (successive halving, ASHA, inside the asynchronous schedule) on the
surrogate evaluator: rungs and their specs, promotion order, no comparison across rungs,
records carrying their rung, determinism, resume after a crash and after SIGKILL, and the
command line."""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from cli_helpers import (
    METAPG,
    SURROGATE,
    finished,
    kill_when,
    last_generation,
    nothing_redone,
    one_line_error,
    resume,
)
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.errors import ConfigError
from metapg_gp.genome.fingerprint import fingerprint
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.search.cache import Outcome
from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig
from metapg_gp.search.evolve import Callback, Evolution
from metapg_gp.search.halving import LadderEvolution
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.ladder import (
    LADDERS,
    Ladder,
    Rung,
    RungSpecs,
    promotion_order,
    rung_seeds,
    stratified_rank,
    stratified_select,
)
from metapg_gp.search.nsga import deap_classes, tournament
from metapg_gp.search.schedule import loop_class, open_run, resume_run
from metapg_gp.search.store import Member, RunStore
from metapg_gp.zoo import sac

runner = CliRunner()
TIMING = {"cpu_s", "wall_s", "utilization", "rung_cpu_s"}
Fitness: Any = deap_classes([1.0, 1.0]).fitness  # type: ignore[attr-defined]


def config(**kw: object) -> EvolutionConfig:
    base: dict[str, object] = {"population": 8, "generations": 6, "seed": 3,
                               "evaluator": SURROGATE_EVALUATOR, "schedule": "async",
                               "fidelity": "pendulum-quick"}
    return EvolutionConfig(**{**base, **kw})  # type: ignore[arg-type]


def rows(logbook: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in logbook]


def keys_by_rung(store: RunStore, specs: RungSpecs) -> dict[int, set[str]]:
    out: dict[int, set[str]] = defaultdict(set)
    for e in store.evaluations("train"):
        out[specs.rung_of(e.key)].add(e.key)
    return dict(out)


class _Entry:
    def __init__(self, values: tuple[float, float], key: str = "") -> None:
        self.fitness = Fitness(values)
        self.key = key


# ---------------------------------------------------------------------------- rungs
def test_rung_specs_of_the_presets() -> None:
    c = config()
    specs = RungSpecs(c)
    assert set(LADDERS) >= {"pendulum", "pendulum-quick", "cartpole"} and specs.top == 3
    assert specs.spec(1).key("d") == c.eval_spec().key("d")  # rung 1: the run's own cache key
    assert [s.budget for s in specs.specs] == ["quick", "medium", "paper"]
    assert [len(s.seeds) for s in specs.specs] == [2, 5, 10]
    assert specs.spec(1).options["hurdle"] and not specs.spec(2).options["hurdle"]
    assert specs.spec(3).options["protocol"] == "train200-eval2000"
    assert [specs.rung_of(specs.key("abc", k)) for k in (1, 2, 3)] == [1, 2, 3]
    assert specs.rung_of("invalid:123") == 0
    assert all(s.labels == {"rung": k} for k, s in enumerate(specs.specs, start=1))
    cart = RungSpecs(config(env="cartpole", fidelity="cartpole"))
    assert cart.spec(3).options["protocol"] == "paper"
    # seeds past S_train continue after its largest seed and skip S_valid / S_test
    odd = config(train_seeds=(0, 1), validation_seeds=(2, 3), test_seeds=(5,))
    assert rung_seeds(5, odd) == (0, 1, 4, 6, 7) and rung_seeds(1, odd) == (0,)


def test_ladders_that_do_not_fit_the_run_are_one_line_errors() -> None:
    with pytest.raises(ConfigError, match="unknown fidelity ladder 'nope'"):
        RungSpecs(config(fidelity="nope"))
    with pytest.raises(ConfigError, match="made for env 'pendulum'"):
        RungSpecs(config(env="cartpole"))
    with pytest.raises(ConfigError, match="starts from budget 'quick'"):
        RungSpecs(config(budget="paper"))
    with pytest.raises(ConfigError, match="asynchronous schedule"):
        config(schedule="generational")
    with pytest.raises(ConfigError, match="instability"):
        RungSpecs(config(objectives=(("f_perf_adj", 1.0), ("instability_gen", -1.0))))
    same = Ladder(name="same", eta=2, rungs=(Rung(budget="quick"),))
    with pytest.raises(ConfigError, match="same way"):  # rung 2 evaluates as rung 1 does
        RungSpecs(config(hurdle=False, protocol="train200-eval200"), same)
    with pytest.raises(ConfigError, match="eta"):
        Ladder(name="x", eta=1, rungs=(Rung(budget="paper"),))


# ---------------------------------------------------------------------------- ranking
def test_promotion_order_is_nsga2_rank_then_crowding() -> None:
    # front 0: a, b, c (b in the middle: least crowded last); front 1: d; front 2: e
    pts = {"a": (0.9, 0.1), "b": (0.5, 0.5), "c": (0.1, 0.9), "d": (0.4, 0.4), "e": (0.0, 0.0)}
    entries = [_Entry(v, k) for k, v in pts.items()]
    order = [entries[i].key for i in promotion_order(entries, 5)]
    assert order[:3] in (["a", "c", "b"], ["c", "a", "b"]) and order[3:] == ["d", "e"]
    assert order[0] == "a"  # equal crowding (both boundary): the earlier position first
    assert [entries[i].key for i in promotion_order(entries, 1)] == ["a"]
    assert promotion_order(entries, 0) == [] and promotion_order([], 3) == []


def _fake(evo: LadderEvolution, digest: str, rung: int, values: tuple[float, float]) -> None:
    """Store a record of candidate ``digest`` at ``rung`` and let it join R_rung."""
    key = evo.rungs.key(digest, rung)
    rec = EvalResult(fingerprint=digest, status=Status.OK,
                     scores={"f_perf_adj": values[0], "f_gen_adj": values[1]})
    spec = evo.rungs.spec(rung)
    evo.store.put_evaluation(key, rec, graph_json=sac().to_json(), env=spec.env,
                             seeds=spec.seeds, budget=spec.budget, evaluator=spec.signature,
                             phase="train", generation=0, source="evaluated")
    evo._enter(key, rec, sac().to_json())


def _ind(evo: LadderEvolution, digest: str, rung: int) -> Any:
    return evo.individual(Member(graph_json=sac().to_json(), key=evo.rungs.key(digest, rung)))


def test_promotions_come_from_the_top_of_the_highest_rung_first() -> None:
    evo = LadderEvolution(config())
    # R_1: nine candidates, the best three by NSGA-II are p1..p3 (eta 3: floor(9/3) = 3)
    values = {"p1": (0.9, 0.2), "p2": (0.2, 0.9), "p3": (0.6, 0.6), "q1": (0.5, 0.1),
              "q2": (0.1, 0.5), "q3": (0.3, 0.3), "q4": (0.2, 0.2), "q5": (0.1, 0.1),
              "q6": (0.05, 0.05)}
    for d, v in values.items():
        _fake(evo, d, 1, v)
    firsts = []
    for _ in range(3):
        found = evo._promotion()
        assert found is not None and found[1] == 2
        firsts.append(found[0])
        _fake(evo, found[0], 2, values[found[0]])  # its rung-2 record arrives
    assert set(firsts) == {"p1", "p2", "p3"}
    assert firsts[0] in ("p1", "p2")  # boundary points of front 0 before the middle one
    # R_2 holds three: the top floor(3/3) = 1 goes to rung 3 before anything else of R_1
    found = evo._promotion()
    assert found is not None and found[1] == 3
    _fake(evo, found[0], 3, (0.5, 0.5))
    assert evo._promotion() is None  # R_1's top 3 and R_2's top 1 are all promoted
    for d, v in (("r1", (0.95, 0.95)), ("r2", (0.01, 0.01)), ("r3", (0.02, 0.02))):
        _fake(evo, d, 1, v)  # |R_1| = 12: top 4, r1 is best
    assert evo._promotion() == ("r1", 2)


def test_a_promotion_in_flight_is_not_promoted_twice() -> None:
    evo = LadderEvolution(config())
    for d, v in (("a", (0.9, 0.9)), ("b", (0.1, 0.1)), ("c", (0.2, 0.2))):
        _fake(evo, d, 1, v)
    assert evo._promotion() == ("a", 2)
    pending = type("P", (), {"key": evo.rungs.key("a", 2)})()
    evo._inflight[7] = [(None, pending)]  # type: ignore[list-item]
    assert evo._promotion() is None  # floor(3 / 3) = 1: only "a", and it is running


def test_selection_and_tournaments_never_compare_rungs() -> None:
    """A rung-1 record that dominates a rung-2 one neither displaces it nor wins against it
    on its scores; the front is the highest rung's."""
    strong, weak = _Entry((0.99, 0.99), "strong"), _Entry((0.1, 0.1), "weak")
    other = _Entry((0.05, 0.5), "other")
    rung = {"strong": 1, "weak": 2, "other": 1}.__getitem__
    kept = stratified_select([strong, other, weak], 1, lambda e: rung(e.key))
    assert [e.key for e in kept] == ["weak"]
    pool = [strong, other, weak]
    stratified_rank(pool, lambda e: rung(e.key))
    assert (weak.fitness.rank, strong.fitness.rank, other.fitness.rank) == (0, 1, 2)
    import random

    wins = {tournament([strong, weak], 1, random.Random(s))[0].key for s in range(20)}
    assert wins == {"weak"}

    evo = LadderEvolution(config())
    _fake(evo, "strong", 1, (0.99, 0.99))
    _fake(evo, "weak", 1, (0.05, 0.05))
    ind_s, ind_w = (_ind(evo, d, 1) for d in ("strong", "weak"))
    evo.fronts[1].update([ind_s, ind_w])
    _fake(evo, "weak", 2, (0.1, 0.1))
    evo.fronts[2].update([_ind(evo, "weak", 2)])
    evo.front = evo._top_front()
    assert [evo.rungs.rung_of(i.key) for i in evo.front] == [2]  # not displaced by "strong"
    assert [i.key for i in evo.fronts[1]] == [evo.rungs.key("strong", 1)]


def test_a_run_keeps_rungs_apart_and_tags_every_record() -> None:
    store = RunStore(":memory:")
    evo = loop_class(config())(config(), store=store)
    assert isinstance(evo, LadderEvolution)
    result = evo.run()
    specs = evo.rungs
    by_rung = keys_by_rung(store, specs)
    assert by_rung.get(2) and by_rung.get(3), "no promotion reached the top rung"
    for e in store.evaluations("train"):
        if not e.key.startswith("invalid:"):
            assert e.record.extra["rung"] == specs.rung_of(e.key)
            assert e.record.budget == specs.spec(specs.rung_of(e.key)).budget
    for k, front in evo.fronts.items():
        assert all(specs.rung_of(i.key) == k for i in front)
    top = max(k for k, f in evo.fronts.items() if len(f))
    assert evo.front is evo.fronts[top] and all(specs.rung_of(i.key) == top
                                                for i in result.front)
    pop = result.population
    for a in pop:  # a higher rung always ranks before a lower one
        for b in pop:
            if evo.stratum(a) > evo.stratum(b):
                assert a.fitness.rank < b.fitness.rank
    for k in (2, 3):  # every promoted candidate ranked in the top 1/eta of the rung below
        below = {key.split("|", 1)[0] for key in by_rung[k - 1]}
        assert {key.split("|", 1)[0] for key in by_rung[k]} <= below
        assert len(by_rung[k]) <= len(by_rung[k - 1]) // evo.eta + 1
    log = list(result.logbook)
    assert all(len(r["rung_evals"]) == 4 and sum(r["rung_evals"]) == r["evals"] for r in log)
    assert sum(r["rung_evals"][3] for r in log) == len(by_rung[3])
    with pytest.raises(ConfigError, match="single-fidelity"):  # a budget's front mixes rungs
        evo.front_at(10)


def test_a_warm_start_holds_the_population_unless_selection_is_distinct() -> None:
    """With the paper's selection the warm start's copies reach the top rung first and keep
    the population (a lower-rung offspring never displaces them; here no promoted mutant is
    non-dominated by SAC): the population is SAC alone, as in the Pendulum discovery run.
    ``distinct`` keeps one member per fingerprint, so candidates of lower rungs are parents.
    The logbook's ``distinct`` counts the population's fingerprints."""
    warm = fingerprint(sac()).digest
    for selection, kinds in (("paper", 1), ("distinct", 8)):
        evo = LadderEvolution(config(selection=selection, generations=4))
        result = evo.run()
        pop = result.population
        assert len({key_fingerprint(i.key) for i in pop}) == kinds == (
            1 if selection == "paper" else len(pop))
        assert list(result.logbook)[-1]["distinct"] == kinds  # the logbook counts them
        strata = {evo.stratum(i) for i in pop}
        assert (strata == {evo.rungs.top}) == (selection == "paper")
        assert warm in {key_fingerprint(i.key) for i in pop}


def test_top_k_of_a_ladder_goes_rung_by_rung_over_its_records(tmp_path: Path) -> None:
    """A ladder's ``best(k)`` (``validate --top``) reads the records of every rung, not the
    population (with the paper's selection it is the warm start alone): the highest rung
    first, each candidate once and at its highest rung, NSGA-II order within a rung, the
    warm start last (at its highest rung); a run opened for reading gives the live run's
    answer."""
    c = config(generations=5)
    warm = fingerprint(sac()).digest
    with RunStore.create(tmp_path / "run", c.to_dict()) as store:
        evo = LadderEvolution(c, store=store)
        result = evo.run()
        assert {key_fingerprint(i.key) for i in result.population} == {warm}
        everyone = evo.best(1000)
        assert key_fingerprint(everyone[-1].key) == warm
        best = everyone[:-1]
        digests = [key_fingerprint(i.key) for i in best]
        assert len(best) > 1 and len(set(digests)) == len(digests) and warm not in digests
        rungs = [evo.rungs.rung_of(i.key) for i in best]
        reached: dict[str, int] = {}
        for e in store.evaluations("train"):
            if not e.key.startswith("invalid:"):
                d = key_fingerprint(e.key)
                reached[d] = max(reached.get(d, 0), evo.rungs.rung_of(e.key))
        highest = max(r for d, r in reached.items() if d != warm)
        assert rungs == sorted(rungs, reverse=True) and rungs[0] == highest >= 2
        assert all(evo.rungs.rung_of(i.key) == reached[key_fingerprint(i.key)]
                   for i in everyone)
        for k in set(rungs):
            at_k = [i for i in best if evo.rungs.rung_of(i.key) == k]
            order = promotion_order(at_k, len(at_k))
            assert order == list(range(len(at_k)))  # already in NSGA-II order
        assert [i.key for i in evo.best(3)] == [i.key for i in best[:3]]
        assert [i.key for i in open_run(store).best(3)] == [i.key for i in best[:3]]


def test_without_a_ladder_nothing_changes() -> None:
    evo = loop_class(config(fidelity=None))(config(fidelity=None))
    assert type(evo).__name__ == "AsyncEvolution"
    log = list(evo.run().logbook)
    assert "rung_evals" not in log[0]
    assert all("rung" not in e.record.extra for e in evo.store.evaluations("train"))


def test_ladder_runs_are_reproducible_by_seed() -> None:
    a, b = LadderEvolution(config()).run(), LadderEvolution(config()).run()
    assert rows(list(a.logbook)) == rows(list(b.logbook))
    assert [i.key for i in a.front] == [i.key for i in b.front]
    assert [i.key for i in a.population] == [i.key for i in b.population]
    c = LadderEvolution(config(seed=11)).run()
    assert rows(list(a.logbook)) != rows(list(c.logbook))


# ---------------------------------------------------------------------------- resume
class _CrashError(Exception):
    pass


class _CrashAfter(Callback):
    """Raise (like a kill) ``records`` records after checkpoint ``gen`` was written."""

    def __init__(self, gen: int, records: int) -> None:
        self.gen, self.records, self.armed, self.seen = gen, records, False, 0

    def on_generation(self, evo: Evolution, record: dict[str, Any]) -> None:
        self.armed = self.armed or record["gen"] == self.gen

    def on_record(self, evo: Evolution, outcome: Outcome) -> None:
        if self.armed:
            self.seen += 1
            if self.seen > self.records:
                raise _CrashError


def test_resume_after_a_crash_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    c = config(generations=7)
    with RunStore.create(tmp_path / "ref", c.to_dict()) as store:
        ref_evo = LadderEvolution(c, store=store)
        ref = ref_evo.run()
        ref_keys = keys_by_rung(store, RungSpecs(c))
        ref_fronts = {k: [i.key for i in f] for k, f in ref_evo.fronts.items()}
    crashed = tmp_path / "crashed"
    with RunStore.create(crashed, c.to_dict()) as store:
        with pytest.raises(_CrashError):
            LadderEvolution(c, store=store, callbacks=[_CrashAfter(3, 5)]).run()
        before = keys_by_rung(store, RungSpecs(c))
        assert before.get(2), "no promotion before the crash"
        evo = resume_run(store)
        assert isinstance(evo, LadderEvolution)
        assert all(len(evo.records[k]) > 0 for k in (1, 2))  # R_k came back
        result = evo.run()
        after = keys_by_rung(store, RungSpecs(c))
        fronts = {k: [i.key for i in f] for k, f in evo.fronts.items()}
    assert all(before[k] <= after[k] for k in before)  # every rung's records kept
    assert after == ref_keys
    assert rows(list(result.logbook)) == rows(list(ref.logbook))
    assert [i.key for i in result.front] == [i.key for i in ref.front]
    assert fronts == ref_fronts


@pytest.mark.slow
def test_kill9_then_resume_keeps_every_rungs_records(tmp_path: Path) -> None:
    """SIGKILL of a real ``metapg evolve --fidelity pendulum-quick`` (serial backend, slowed
    surrogate) between checkpoints; ``metapg resume`` redoes no finished evaluation, keeps
    every rung's records and ends as the uninterrupted run."""
    args = ["--fidelity", "pendulum-quick", "--generations", "5", "--population", "6",
            "--seed", "2", "--backend", "serial", "--quiet", "--evaluator",
            "metapg_gp.scoring.surrogate:slow_evaluate"]
    ref = tmp_path / "ref"
    r = runner.invoke(app, ["evolve", "--run-dir", str(ref), *args])
    assert r.exit_code == 0, r.output
    killed = tmp_path / "killed"
    db = killed / "run.sqlite"
    kill_when([*METAPG, "evolve", "--run-dir", str(killed), *args],
              lambda: last_generation(db) >= 2, "generation 2",
              settle=0.25)  # one or two more evaluations past the checkpoint
    assert last_generation(db) < 5
    before = finished(db)
    with RunStore.open(ref) as store:
        specs = RungSpecs(EvolutionConfig.from_dict(store.config))
    assert any(specs.rung_of(k) >= 2 for k in before), "killed before any promotion"
    resume(killed)
    nothing_redone(before, finished(db))
    with RunStore.open(killed) as a, RunStore.open(ref) as b:
        assert rows(a.logbook()) == rows(b.logbook())
        assert keys_by_rung(a, specs) == keys_by_rung(b, specs)
    fronts = [json.loads((d / "pareto.json").read_text())["members"] for d in (killed, ref)]
    assert [m["fingerprint"] for m in fronts[0]] == [m["fingerprint"] for m in fronts[1]]


# ---------------------------------------------------------------------------- command line
def test_cli_fidelity(tmp_path: Path) -> None:
    bad = runner.invoke(app, ["evolve", "--run-dir", str(tmp_path / "x"), "--fidelity", "nope",
                              "--quiet", *SURROGATE])
    one_line_error(bad, "unknown fidelity ladder 'nope'; expected one of: cartpole, pendulum, "
                        "pendulum-quick")
    assert not (tmp_path / "x").exists()
    wrong = runner.invoke(app, ["evolve", "--run-dir", str(tmp_path / "y"), "--fidelity",
                                "cartpole", "--quiet", *SURROGATE])
    one_line_error(wrong, "made for env 'cartpole'")
    d = tmp_path / "run"
    ok = runner.invoke(app, ["evolve", "--run-dir", str(d), "--fidelity", "pendulum-quick",
                             "--generations", "3", "--population", "6", "--backend", "serial",
                             "--quiet", *SURROGATE])
    assert ok.exit_code == 0, ok.output
    with RunStore.open(d) as store:
        assert store.config["fidelity"] == "pendulum-quick"
        assert store.config["schedule"] == "async"
        assert all("rung_evals" in row for row in store.logbook())
    shown = runner.invoke(app, ["show", str(d)])
    assert shown.exit_code == 0, shown.output
    assert "rung 0 (hurdle):" in shown.output and "rung 3:" in shown.output
    assert re.search(r"top rung 3: [\d.]+ evaluations per CPU-hour of the ladder", shown.output)
    again = runner.invoke(app, ["resume", str(d), "--generations", "4", "--backend", "serial",
                                "--quiet"])
    assert again.exit_code == 0, again.output
    with RunStore.open(d) as store:
        assert len(store.logbook()) == 5
    listed = runner.invoke(app, ["presets"])
    assert listed.exit_code == 0 and "pendulum-quick (eta 3, env pendulum" in listed.output
    assert "pendulum (eta 3, env pendulum, from budget paper, protocol train200-eval2000)" \
        in listed.output
    assert "(protocol train200-eval2000)" in listed.output  # pendulum-ladder's own protocol
    quick = runner.invoke(app, ["evolve", "--run-dir", str(tmp_path / "z"), "--fidelity",
                                "pendulum", "--quiet", *SURROGATE])
    one_line_error(quick, "starts from budget 'paper'; the run's budget is 'quick'")


def test_the_measured_pendulum_ladder_and_its_preset() -> None:
    """The ladder chosen from the proxy measurement: the paper budget (train200-eval2000)
    on S_train after the paper hurdle, then on 10 seeds; ``pendulum-ladder`` runs it."""
    from metapg_gp.search.presets import resolve_config

    c = resolve_config("pendulum-ladder", overrides={"evaluator": SURROGATE_EVALUATOR})
    assert (c.budget, c.protocol, c.fidelity, c.schedule) == (
        "paper", "train200-eval2000", "pendulum", "async")
    specs = RungSpecs(c)
    assert specs.top == 2 and [s.budget for s in specs.specs] == ["paper", "paper"]
    assert [len(s.seeds) for s in specs.specs] == [3, 10]
    assert specs.spec(1).options["hurdle"] and not specs.spec(2).options["hurdle"]
    assert {s.options["protocol"] for s in specs.specs} == {"train200-eval2000"}
    with pytest.raises(ConfigError, match="starts from protocol 'train200-eval2000'"):
        RungSpecs(c.with_(protocol="paper"))
    # a preset's settings yield to the caller's
    assert resolve_config("pendulum-ladder", overrides={
        "evaluator": SURROGATE_EVALUATOR, "schedule": "async", "population": 8}).population == 8


def test_rung_summary_counts_the_top_rung_per_cpu_hour() -> None:
    from metapg_gp.reports.tables import rung_summary

    log = [{"rung_evals": [2, 3], "rung_cpu_s": [60.0, 900.0]},
           {"rung_evals": [1, 2, 1], "rung_cpu_s": [30.0, 600.0, 1_410.0]}]
    line = rung_summary(log)
    assert "rung 0 (hurdle): 3 evaluations, 90.0 CPU-s" in line
    assert "rung 2: 1 evaluations, 1410.0 CPU-s" in line
    # one top-rung evaluation in 3,000 CPU-s
    assert line.endswith("top rung 2: 1.2 evaluations per CPU-hour of the ladder")
    assert rung_summary([{"evals": 3}]) == ""
