"""Algorithm 1 on DEAP: NSGA-II wiring (ZDT1), the loop with the surrogate, phases, resume."""

from __future__ import annotations

import copy
import json
import math
import random
import shutil
from collections.abc import Sequence
from typing import Any

import pytest
from deap import base, benchmarks, creator, tools
from deap.benchmarks.tools import hypervolume
from hypothesis import given, settings
from hypothesis import strategies as st

from metapg_gp.errors import ConfigError
from metapg_gp.genome.graph import LossGraph, Node
from metapg_gp.reports import plots
from metapg_gp.reports.exports import export_run
from metapg_gp.reports.plots import plot_run
from metapg_gp.reports.tables import show_run
from metapg_gp.scoring.records import EvalResult, Status, failure_score, finite_scores
from metapg_gp.scoring.stats import paired_difference, verdict
from metapg_gp.scoring.surrogate import evaluate as surrogate
from metapg_gp.search.config import SCHEDULES, SURROGATE_EVALUATOR, EvolutionConfig
from metapg_gp.search.evolve import Callback, Evolution
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.loop import NSGA2Loop
from metapg_gp.search.nsga import (
    WORST_MINIMIZED,
    assign_rank_crowding,
    binary_tournament,
    deap_classes,
    objective_values,
    rank_and_select,
    sel_nsga2,
    sort_nondominated,
    with_instability,
)
from metapg_gp.search.phases import merge, meta_test, validate
from metapg_gp.search.results import RunView
from metapg_gp.search.schedule import LOOPS, AsyncEvolution, loop_class, open_run, resume_run
from metapg_gp.search.store import RunStore
from metapg_gp.zoo import GraphBuilder, sac

OBJ = ("f_perf_adj", "f_gen_adj")


def config(**kw: object) -> EvolutionConfig:
    base_kw: dict[str, object] = {"population": 10, "generations": 6,
                                  "evaluator": SURROGATE_EVALUATOR, "seed": 3}
    base_kw.update(kw)
    return EvolutionConfig(**base_kw)  # type: ignore[arg-type]


def log_rows(logbook: list[dict]) -> list[dict]:
    """Logbook rows without the timing column."""
    timing = {"cpu_s", "wall_s", "utilization"}  # measured, not determined by the seed
    return [{k: v for k, v in row.items() if k not in timing} for row in logbook]


# ---------------------------------------------------------------------------- NSGA-II wiring
def test_zdt1_hypervolume_with_our_selection() -> None:
    """The loop the evolution runs (rank/crowding tournament + selNSGA2) on DEAP's ZDT1 test,
    with DEAP's SBX crossover and polynomial mutation as its variation, reaches the front;
    with random environmental selection in place of selNSGA2 it does not. (Parent selection
    barely matters on ZDT1, random parents score the same, so the tournament's direction is
    tested in test_operators.py.)"""
    if not hasattr(creator, "ZDT1Fitness_metapg"):
        creator.create("ZDT1Fitness_metapg", base.Fitness, weights=(-1.0, -1.0))
        creator.create("ZDT1Individual_metapg", list, fitness=creator.ZDT1Fitness_metapg)
    ind_cls = creator.ZDT1Individual_metapg
    ndim, mu, ngen, lo, up = 30, 48, 150, 0.0, 1.0
    random.seed(64)  # DEAP's SBX and polynomial mutation draw from the global module
    rng = random.Random(64)

    class Loop(NSGA2Loop):
        def vary(self, parents: Sequence) -> list:
            children = [ind_cls(p) for p in parents]
            for a, b in zip(children[::2], children[1::2]):
                if rng.random() <= 0.9:
                    tools.cxSimulatedBinaryBounded(a, b, eta=20.0, low=lo, up=up)
            for c in children:
                tools.mutPolynomialBounded(c, eta=20.0, low=lo, up=up, indpb=1.0 / ndim)
            return children

    def evaluate(individuals: Sequence) -> None:
        for ind in individuals:
            ind.fitness.values = benchmarks.zdt1(ind)

    def run(select: Any) -> float:
        random.seed(64)
        loop = Loop(mu=mu, evaluate=evaluate, mutate=ind_cls, rng=rng, select=select)
        pop = [ind_cls(rng.uniform(lo, up) for _ in range(ndim)) for _ in range(mu)]
        result = loop.run(pop, generations=ngen)
        return hypervolume(rank_and_select(result.population + result.offspring, mu),
                           [11.0, 11.0])

    def random_selection(pool: Sequence, k: int) -> list:
        chosen = rng.sample(list(pool), k)
        assign_rank_crowding(chosen)  # the tournament reads them
        return chosen

    ours, chance = run(rank_and_select), run(random_selection)
    assert ours > 119.5 and chance < 117 and ours - chance > 3, (ours, chance)


@st.composite
def _fitness_lists(draw: st.DrawFn) -> tuple[list, int]:
    """Individuals with 1-3 weighted objectives on a coarse grid (so that equal values and
    ties in crowding are common), and a k from 0 to past their number."""
    weights = draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=1, max_size=3))
    grid = draw(st.sampled_from([1, 3, 30]))
    values = draw(st.lists(st.tuples(*[st.integers(0, grid)] * len(weights)), max_size=40))
    ind_cls = deap_classes(weights, base_class=list)
    inds = []
    for i, v in enumerate(values):
        ind = ind_cls([i])
        ind.fitness.values = tuple(map(float, v))
        inds.append(ind)
    return inds, draw(st.integers(0, len(inds) + 2))


@settings(max_examples=300, deadline=None)
@given(_fitness_lists(), st.booleans())
def test_sort_and_select_return_what_deap_returns(case: tuple[list, int], first: bool) -> None:
    """The array sort and selection against DEAP's: the same individuals, the same order,
    the same crowding distances (so a run draws as it did with DEAP's own)."""
    inds, k = case

    def ids(fronts: list) -> list:
        return [[id(x) for x in f] for f in fronts]

    assert ids(sort_nondominated(inds, k, first)) == ids(tools.sortNondominated(inds, k, first))
    theirs = [(id(x), x.fitness.crowding_dist) for x in tools.selNSGA2(inds, k)]
    assert [(id(x), x.fitness.crowding_dist) for x in sel_nsga2(inds, k)] == theirs
    kept = rank_and_select(inds, k)
    assert [id(x) for x in kept] == [i for i, _ in theirs]
    for rank, front in enumerate(tools.sortNondominated(kept, len(kept))):
        assert all(x.fitness.rank == rank for x in front)


def test_binary_tournament_any_size_and_deterministic() -> None:
    ind_cls = deap_classes([1.0, 1.0], base_class=list)
    pop = [ind_cls([i]) for i in range(5)]
    for i, ind in enumerate(pop):
        ind.fitness.values = (i, 4 - i)
    chosen = rank_and_select(pop, 5)
    a = binary_tournament(chosen, 7, random.Random(1))
    b = binary_tournament(chosen, 7, random.Random(1))
    assert len(a) == 7 and [x[0] for x in a] == [x[0] for x in b]
    assert binary_tournament(chosen[:1], 3, random.Random(0)) == [chosen[0]] * 3


def test_creator_classes_created_once() -> None:
    assert deap_classes([1.0, 1.0]) is deap_classes([1.0, 1.0])
    three = deap_classes([1.0, 1.0, -1.0])
    assert three.__name__.startswith("MetaPGIndividual_") and issubclass(three, LossGraph)
    assert three(sac().nodes).fitness.weights == (1.0, 1.0, -1.0)


def test_objective_values_never_non_finite() -> None:
    objs = (("f_perf_adj", 1.0), ("instability_perf", -1.0))
    ok = EvalResult(fingerprint="x", status=Status.OK,
                    scores={"f_perf_adj": 0.5, "instability_perf": 0.1})
    nan = EvalResult(fingerprint="x", status=Status.OK,
                     scores={"f_perf_adj": math.nan, "instability_perf": 0.1})
    failed = EvalResult.failure(Status.HURDLE_FAILED, "hurdle")
    assert objective_values(ok, objs) == (0.5, 0.1)
    # failures sit below every attainable mean - kappa * std (>= -kappa / 2): -1 - kappa
    assert objective_values(nan, objs) == (failure_score(1.0), WORST_MINIMIZED) == (-2.0, 1e15)
    assert objective_values(failed, objs) == (-2.0, WORST_MINIMIZED)


def test_instability_against_the_warm_start() -> None:
    ref = EvalResult(fingerprint="w", status=Status.OK,
                     scores={"f_perf_std": 0.1, "f_gen_std": 0.2},
                     per_seed={"f_perf": [0.4, 0.6], "f_gen": [0.2, 0.6]})
    rec = EvalResult(fingerprint="x", status=Status.OK, scores={"f_perf_adj": 0.3},
                     per_seed={"f_perf": [0.1, 0.5], "f_gen": [0.5, 0.5]})
    out = with_instability(rec, ref)
    assert out.scores["instability_perf"] == pytest.approx(2.0)
    assert out.scores["instability_gen"] == 0.0 and "instability_perf" not in rec.scores
    assert with_instability(ref, ref).scores["instability_gen"] == pytest.approx(1.0)
    assert with_instability(EvalResult.failure(Status.ERROR, "x"), ref).scores == {}


def test_config_round_trip_and_checks() -> None:
    c = config(objectives=(("f_perf_adj", 1.0), ("f_gen_adj", 1.0), ("instability_gen", -1.0)))
    assert EvolutionConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(ValueError, match="disjoint"):
        config(train_seeds=(0, 1), validation_seeds=(1, 2))
    with pytest.raises(ValueError, match="generations, max_evaluations or max_cpu_hours"):
        config(generations=None)
    sets = EvolutionConfig.seed_sets(3)
    assert sets["validation_seeds"] == (1000, 1001, 1002) and sets["test_seeds"][0] == 2000


# ---------------------------------------------------------------------------- surrogate
def _with_op(op: str) -> LossGraph:
    """SAC with the critic loss wrapped in ``op`` (active)."""
    g = sac()
    nodes = list(g.nodes[:-2])
    nodes.append(Node(op, (g.nodes[-1].args[0],)))
    return LossGraph([*nodes, g.nodes[-2], Node("critic_loss", (len(nodes) - 1,))])


def test_surrogate_is_a_deterministic_function_of_the_graph() -> None:
    a, b = surrogate(sac(), "pendulum", [0, 1]), surrogate(sac(), "pendulum", [0, 1])
    assert a.status is Status.OK and a.scores == b.scores and set(OBJ) <= set(a.scores)
    assert a.extra["per_config"]["mass"]["values"][0] == 0.1
    assert surrogate(_with_op("sin"), "pendulum", [0]).status is Status.ERROR
    nan = surrogate(_with_op("exp"), "pendulum", [0, 1], hurdle=False)
    assert nan.status is Status.OK and math.isnan(nan.scores["f_gen_adj"])
    assert surrogate(sac(), "nope", [0]).status is Status.ERROR
    b = GraphBuilder()
    dead = b.build(b.op("mean_all", b.r), b.op("mean_all", b.r))
    assert surrogate(dead, "pendulum", [0]).status is Status.NO_LEARNING_SIGNAL


# ---------------------------------------------------------------------------- the loop
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("run") / "r"
    cfg = config(population=12, generations=8)
    with RunStore.create(d, cfg.to_dict()) as store:
        from metapg_gp.reports.exports import Exports

        result = Evolution(cfg, store=store, callbacks=[Exports()]).run()
    return d, result


def test_whole_evolution_with_surrogate(run_dir) -> None:
    d, result = run_dir
    assert result.generation == 8 and len(result.logbook) == 9
    rows = result.logbook
    assert rows[0]["evals"] + rows[0]["cache_hits"] + rows[0]["invalid"] == 24
    assert all(r["evals"] + r["cache_hits"] + r["invalid"] == 12 for r in rows[1:])
    with RunStore.open(d) as store:
        recs = [ev.record for ev in store.evaluations("train")]
        assert store.count_evaluations() == len(recs)
        trained = [ev for ev in store.evaluations("train") if ev.source == "evaluated"]
        assert sum(r["evals"] for r in store.logbook()) == len(trained)  # each counted once
        assert all(r["cpu_s"] >= 0 for r in store.logbook())
        statuses = {r.status for r in recs}
        # every failure path of the loop ran: hurdle, rule-based error, no learning signal
        # (rejected by the fingerprint without training) and an OK record with a NaN score
        assert {Status.OK, Status.HURDLE_FAILED, Status.ERROR,
                Status.NO_LEARNING_SIGNAL} <= statuses
        assert any(r.status is Status.OK and not finite_scores(r, OBJ) for r in recs)
        assert sum(r["invalid"] for r in store.logbook()) > 0
        assert sum(r["hurdle"] for r in store.logbook()) == sum(
            r.status is Status.HURDLE_FAILED for r in recs)
        assert log_rows(store.logbook()) == log_rows(list(result.logbook))
        view = RunView(store)
        assert [m.key for m in view.members] == [ind.key for ind in result.front]
    # failed or non-finite individuals never reach the first front
    assert result.front and all(finite_scores(ind.record, OBJ) for ind in result.front)
    first = tools.sortNondominated(result.population + result.offspring,
                                   len(result.population) * 2, first_front_only=True)[0]
    assert all(finite_scores(ind.record, OBJ) for ind in first)
    pareto = json.loads((d / "pareto.json").read_text())
    assert pareto["members"] and all(m["meta_train"]["status"] == "ok" for m in pareto["members"])
    assert pareto["reference"]["name"] == "sac"
    assert all(m["formulas"] for m in pareto["members"])
    csv_lines = (d / "logbook.csv").read_text().splitlines()
    assert csv_lines[0].startswith("gen,evals,cache_hits") and len(csv_lines) == 10


def test_show_plot_and_phases(run_dir, tmp_path, monkeypatch) -> None:
    d, result = run_dir
    text = show_run(d)
    assert "SAC" in text and "best-performer" in text and "L_" in text
    assert "instab_perf (σ/σ_SAC)" in text
    lines = plot_run(d)
    assert (d / "population.png").stat().st_size > 0 and (d / "perturbation.png").exists()
    assert len(lines) == 3 and (d / "hypervolume.png").stat().st_size > 0
    arm = tmp_path / "arm" / "run"  # another arm of the experiment, its curve beside d's
    arm_cfg = config(population=4, generations=1, selection="distinct", mutation="active")
    with RunStore.create(arm, arm_cfg.to_dict()) as store:
        Evolution(arm_cfg, store=store).run()
    drawn: dict[str, Any] = {}
    with monkeypatch.context() as m:
        m.setattr(plots, "plot_hypervolume", lambda curves, path, **kw: drawn.update(curves))
        plot_run(d, compare=[arm])
    label = f"arm/run: generational, distinct selection, active mutation, seed {arm_cfg.seed}"
    assert list(drawn) == [f"{d.parent.name}/r: generational, paper selection, paper mutation, "
                           f"seed {arm_cfg.seed}", label]
    assert len(drawn[label]) == 2  # the arm's logbook: generations 0 and 1
    entry = validate(d, seeds=3)
    assert entry["seeds"] == [1000, 1001, 1002] and entry["members"]
    with RunStore.open(d) as store:
        view = RunView(store)
        assert view.members and all(m.validation is not None for m in view.members)
        assert view.reference is not None and view.reference.validation is not None
        assert all(r.record.seeds == [1000, 1001, 1002]
                   for r in store.evaluations("validate"))
    assert "valid f_perf_adj" in show_run(d)
    out = meta_test(d, "cartpole", member="best-performer")
    text = show_run(d)  # held-out phases paired with SAC by seed, with verdicts
    block = text[text.index("meta-validation, S_valid [1000, 1001, 1002]: seed-paired"):]
    with RunStore.open(d, readonly=True) as store:
        view = RunView(store)
        assert view.reference is not None and view.reference.validation is not None
        for m in view.validated:
            rec, ref = m.validation, view.reference.validation
            assert rec is not None
            if not rec.status.failed:
                want = paired_difference(rec.per_seed["f_perf"], ref.per_seed["f_perf"])
                line = next(x for x in block.splitlines() if x.startswith(m.fingerprint[:10]))
                assert (f" {want.value:+.3f} [{want.low:+.3f}, {want.high:+.3f}] "
                        f"{verdict(want)}") in line
    assert "meta-test on cartpole, seeds [2000, 2001] (best-performer)" in block
    export_run(d)
    assert out["seeds"] == [2000, 2001] and out["record"].env == "cartpole"
    pareto = json.loads((d / "pareto.json").read_text())
    assert any(m["meta_test"] for m in pareto["members"])
    assert any(m["meta_validation"] for m in pareto["members"])
    with pytest.raises(ValueError, match="out of range"):
        meta_test(d, "cartpole", member="99")
    plot_run(d)  # with a meta-validation panel


def test_members_equal_to_a_zoo_loss_are_named(run_dir) -> None:
    """A member with a zoo loss's gradient fingerprint is named as that loss (the warm start
    itself is SAC); every name given is a true match."""
    from metapg_gp.genome.fingerprint import fingerprint
    from metapg_gp.zoo import get_loss

    d, _ = run_dir
    with RunStore.open(d, readonly=True) as store:
        view = RunView(store)
        assert view.reference is not None and view.zoo_match(view.reference) == "sac"
        for m in view.members:
            name = view.zoo_match(m)
            assert name is None or fingerprint(get_loss(name)).digest == m.fingerprint
    pareto = json.loads((d / "pareto.json").read_text())
    assert all("zoo" in m for m in pareto["members"])


def test_front_at_a_budget(run_dir, tmp_path) -> None:
    """The front of the first n trainings: the final front at the run's whole budget, a
    non-dominated set of early trainings below it, and what ``validate --at`` validates."""
    src, result = run_dir
    d = tmp_path / "copy"
    shutil.copytree(src, d)
    with RunStore.open(d) as store:
        evo = open_run(store)
        total = sum(r["evals"] for r in store.logbook())
        assert {i.key for i in evo.front_at(total)} == {i.key for i in result.front}
        assert {i.key for i in evo.front_at(10 * total)} == {i.key for i in result.front}
        trained = [e.key for e in store.evaluations("train") if e.source == "evaluated"]
        early = evo.front_at(7)
        assert early and {i.key for i in early} <= set(trained[:7])
        first = tools.sortNondominated(early, len(early), first_front_only=True)[0]
        assert len(first) == len(early)  # none dominates another
        with pytest.raises(ConfigError, match="at least 1"):
            evo.front_at(0)
    entry = validate(d, seeds=2, at=7)
    assert entry["selection"] == "front at 7 trainings"
    assert set(entry["members"]) == {i.key for i in early}
    with pytest.raises(ConfigError, match="one of"):
        validate(d, seeds=2, at=7, top=3)


def test_top_k_is_the_best_distinct_candidates_the_warm_start_last(run_dir,
                                                                  tmp_path) -> None:
    """``validate --top K`` re-scores K distinct candidates of the final population in
    NSGA-II order, never a copy, and the warm start (validated as the reference anyway) only
    when fewer than K others remain."""
    from metapg_gp.genome.fingerprint import fingerprint

    src, _ = run_dir
    d = tmp_path / "copy"
    shutil.copytree(src, d)
    warm = fingerprint(sac()).digest
    with RunStore.open(d) as store:
        evo = open_run(store)
        final = evo.final_population
        copies = [copy.deepcopy(ind) for ind in final] * 3
        evo.population, evo.offspring = copies, []  # the final population: copies of each
        usable = {key_fingerprint(i.key) for i in final if evo.usable(i)}
        distinct = usable - {warm}
        best = evo.best(len(usable) + 5)
        digests = [key_fingerprint(i.key) for i in best]
        assert len(digests) == len(set(digests)) and set(digests) == usable
        assert warm not in usable or digests[-1] == warm  # the warm start last
        head = evo.best(len(distinct))
        assert [i.key for i in head] == [i.key for i in best[:len(distinct)]]
        assert warm not in {key_fingerprint(i.key) for i in head}
        evo.population = [ind for ind in copies if key_fingerprint(ind.key) == warm]
        if evo.population:  # only the warm start left: it is the one candidate
            assert [key_fingerprint(i.key) for i in evo.best(3)] == [warm]
    entry = validate(d, seeds=2, top=2)
    assert entry["selection"] == "top 2" and len(entry["members"]) == min(2, len(usable))
    assert warm not in {key_fingerprint(k) for k in entry["members"]} or len(distinct) < 2


def test_merge_repeats(run_dir, tmp_path) -> None:
    d, result = run_dir
    other = tmp_path / "other"
    cfg = config(population=12, generations=3, seed=11)
    with RunStore.create(other, cfg.to_dict()) as store:
        Evolution(cfg, store=store).run()
    out = merge([d, other], tmp_path / "merged")
    export_run(out)
    with RunStore.open(out) as store:
        view = RunView(store)
        assert len(view.evo.population) == 24
        assert view.members and store.get_meta("merged_from")
        with pytest.raises(ValueError, match="cannot be resumed"):
            resume_run(store)
    assert (out / "pareto.json").exists()
    with pytest.raises(ValueError, match="differs"):
        bad = tmp_path / "bad"
        cfg2 = config(population=4, generations=0, env="cartpole")
        with RunStore.create(bad, cfg2.to_dict()) as store:
            Evolution(cfg2, store=store).run()
        merge([d, bad], tmp_path / "merged2")


def test_same_seed_same_run_and_three_objectives() -> None:
    a = Evolution(config()).run()
    b = Evolution(config()).run()
    assert log_rows(list(a.logbook)) == log_rows(list(b.logbook))
    assert [i.key for i in a.front] == [i.key for i in b.front]
    c = Evolution(config(seed=4)).run()
    assert [i.key for i in a.population] != [i.key for i in c.population]
    three = Evolution(config(objectives=(("f_perf_adj", 1.0), ("f_gen_adj", 1.0),
                                         ("instability_perf", -1.0)))).run()
    assert all(len(i.fitness.values) == 3 for i in three.front)
    assert three.front and all(math.isfinite(i.record.scores["instability_perf"])
                               for i in three.front)
    assert "best_instability_perf" in three.logbook[0]


class _Crash(Callback):
    """Raises after ``n`` finished evaluations of generation ``gen`` (a crash mid-generation)."""

    def __init__(self, gen: int, n: int) -> None:
        self.gen, self.n = gen, n

    def on_record(self, evo: Evolution, outcome) -> None:
        if evo.generation == self.gen and outcome.source == "evaluated":
            self.n -= 1
            if self.n == 0:
                raise KeyboardInterrupt


def test_crash_mid_generation_then_resume_matches(tmp_path) -> None:
    cfg = config(generations=6)
    ref = Evolution(cfg).run()
    with RunStore.create(tmp_path / "r", cfg.to_dict()) as store:
        with pytest.raises(KeyboardInterrupt):
            Evolution(cfg, store=store, callbacks=[_Crash(gen=3, n=1)]).run()
        assert store.last_generation() == 2
        before = {ev.key: ev.created for ev in store.evaluations()}
    with RunStore.open(tmp_path / "r") as store:
        res = resume_run(store).run()
        after = {ev.key: ev.created for ev in store.evaluations()}
    assert all(after[k] == t for k, t in before.items())  # nothing finished was redone
    assert log_rows(list(res.logbook)) == log_rows(list(ref.logbook))
    assert [i.key for i in res.front] == [i.key for i in ref.front]
    assert [i.key for i in res.population] == [i.key for i in ref.population]


def test_resume_extends_a_finished_run(tmp_path) -> None:
    long = Evolution(config(generations=5)).run()
    with RunStore.create(tmp_path / "r", config(generations=2).to_dict()) as store:
        Evolution(config(generations=2), store=store).run()
        res = resume_run(store, generations=5).run()
    assert log_rows(list(res.logbook)) == log_rows(list(long.logbook))


def test_one_table_picks_the_loop_of_a_stored_run(tmp_path) -> None:
    """Every schedule a config accepts has a loop in the table, and a stored run is opened
    and resumed with its own schedule's loop."""
    assert set(LOOPS) == set(SCHEDULES)
    assert loop_class(config()) is Evolution
    assert loop_class(config(schedule="async")) is AsyncEvolution
    for schedule, kind in LOOPS.items():
        cfg = config(generations=1, schedule=schedule)
        with RunStore.create(tmp_path / schedule, cfg.to_dict()) as store:
            loop_class(cfg)(cfg, store=store).run()
            opened, resumed = open_run(store), resume_run(store, generations=2)
            assert type(opened) is kind and type(resumed) is kind
            assert opened.generation == resumed.generation == 1
            assert resumed.run().generation == 2


def test_evaluation_budget_stops_the_run() -> None:
    res = Evolution(config(generations=None, max_evaluations=6)).run()
    assert res.evaluations >= 6 and sum(r["evals"] for r in res.logbook[:-1]) < 6


def hundred_cpu_s_evaluate(graph, env, seeds, budget="quick", **kw):
    """The surrogate, each training reported as 100 CPU-seconds (a CPU budget to test)."""
    rec = surrogate(graph, env, seeds, budget, **kw)
    rec.extra["cpu_s"] = 100.0
    return rec


@pytest.mark.parametrize("schedule", ["generational", "async"])
def test_cpu_budget_stops_the_run_and_counts_across_a_resume(tmp_path, schedule: str) -> None:
    """``max_cpu_hours`` stops the run once its trainings reach it (the generational schedule
    ends its generation first; the asynchronous one starts nothing more), counted over the
    whole run: a resume with a larger budget goes on from the stored logbook's sum."""
    cfg = config(population=4, generations=None, max_cpu_hours=0.5, schedule=schedule,
                 evaluator="test_evolve:hundred_cpu_s_evaluate")  # 1,800 CPU-s: 18 trainings
    with RunStore.create(tmp_path / "r", cfg.to_dict()) as store:
        first = loop_class(cfg)(cfg, store=store)
        rows = [r["cpu_s"] for r in first.run().logbook]
        # the step that crossed the budget: the last generation, or the last offspring
        last = rows[-1] if schedule == "generational" else 100.0
        assert 1800 <= first.cpu_spent < 1800 + last
        if schedule == "generational":
            assert first.cpu_spent == sum(rows)
        assert EvolutionConfig.from_dict(store.config).max_cpu_hours == 0.5
        again = resume_run(store, max_cpu_hours=1.0)
        assert again.cpu_s == pytest.approx(sum(r["cpu_s"] for r in store.logbook()))
        more = [r["cpu_s"] for r in again.run().logbook]
        last = more[-1] if schedule == "generational" else 100.0
        assert 3600 <= again.cpu_spent < 3600 + last and len(more) > len(rows)
    with pytest.raises(ValueError, match="max_cpu_hours must be a positive number"):
        config(max_cpu_hours=0.0)


def test_export_run_rewrites_outputs(run_dir) -> None:
    d, _ = run_dir
    paths = export_run(d)
    assert [p.name for p in paths] == ["pareto.json", "logbook.csv"]


def no_per_config_evaluate(graph, env, seeds, budget="quick", **kw):
    """The surrogate without per-config returns (an evaluator that does not record them)."""
    rec = surrogate(graph, env, seeds, budget, **kw)
    rec.extra.pop("per_config", None)
    return rec


def test_perturbation_plot_skipped_without_per_config(tmp_path) -> None:
    cfg = config(population=4, generations=1, evaluator="test_evolve:no_per_config_evaluate")
    with RunStore.create(tmp_path / "r", cfg.to_dict()) as store:
        Evolution(cfg, store=store).run()
    lines = plot_run(tmp_path / "r")
    assert (tmp_path / "r" / "population.png").exists()
    assert "skipping the perturbation plot" in lines[1]
    assert not (tmp_path / "r" / "perturbation.png").exists()
