"""Run store (SQLite, WAL) and the fingerprint cache in front of the backends."""

from __future__ import annotations

import json
import math
import os
import random
import sqlite3

import pytest

from metapg_gp.genome.mutation import mutate
from metapg_gp.genome.sampling import pad
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.search.backends import SerialBackend
from metapg_gp.search.cache import CachedEvaluation
from metapg_gp.search.config import SURROGATE_EVALUATOR
from metapg_gp.search.database import connect_sqlite
from metapg_gp.search.keys import eval_key, graph_hash, key_fingerprint
from metapg_gp.search.schema import FORMAT, PACKED, PLAIN_FORMAT, TABLES, unpack
from metapg_gp.search.store import (
    Member,
    RunStore,
    StoreError,
    rng_state_from_json,
    rng_state_to_json,
)
from metapg_gp.search.tasks import EvalSpec, EvalTask, run_task
from metapg_gp.zoo import GraphBuilder, sac

SPEC = EvalSpec(env="pendulum", seeds=(0, 1), budget="quick", evaluator=SURROGATE_EVALUATOR)


def test_create_open_and_errors(tmp_path) -> None:
    with RunStore.create(tmp_path / "r", {"env": "pendulum"}) as store:
        assert store.config == {"env": "pendulum"}
        mode = store.db.execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"
    with pytest.raises(StoreError, match="already holds a run"):
        RunStore.create(tmp_path / "r", {})
    with RunStore.open(tmp_path / "r") as store:
        assert store.config["env"] == "pendulum"
    with pytest.raises(StoreError, match="does not exist"):
        RunStore.open(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError, match="not a run directory"):
        RunStore.open(tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "run.sqlite").write_bytes(b"this is not sqlite, just garbage " * 100)
    with pytest.raises(StoreError, match="not a MetaPG run store"):
        RunStore.open(tmp_path / "bad")
    other = tmp_path / "other"
    other.mkdir()
    sqlite3.connect(other / "run.sqlite").execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(StoreError, match="not a MetaPG run store"):
        RunStore.open(other)


def test_the_on_disk_format_and_its_keys(tmp_path) -> None:
    """A fresh store holds the schema's tables with the columns stores already on disk have;
    the Optuna study's connection is opened as the store's (WAL writer, read-only reader)."""
    with RunStore.create(tmp_path / "r", {}) as store:
        names = {r[0] for r in store.db.execute("SELECT name FROM sqlite_master WHERE "
                                                "type='table'").fetchall()}
        columns = [r[1] for r in store.db.execute("PRAGMA table_info(evaluations)").fetchall()]
        assert names == set(TABLES) and store.get_meta("format") == FORMAT == "metapg-run/2"
    assert columns == ["key", "fingerprint", "env", "seeds", "budget", "evaluator", "phase",
                       "generation", "source", "graph", "status", "scores", "per_seed",
                       "wall_time", "error", "record", "created"]
    key = eval_key("d1g", "pendulum", [0, 1], "quick", "e")
    assert key == "d1g|pendulum|0,1|quick|e" and key_fingerprint(key) == "d1g"
    assert key_fingerprint("invalid:" + graph_hash("{}")) == "invalid:" + graph_hash("{}")
    writer = connect_sqlite(tmp_path / "o.sqlite")
    assert writer.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    writer.execute("CREATE TABLE t (x)")
    reader = connect_sqlite(tmp_path / "o.sqlite", readonly=True)
    with pytest.raises(sqlite3.OperationalError, match="readonly"):
        reader.execute("INSERT INTO t VALUES (1)")
    writer.close()
    reader.close()


def test_evaluation_round_trip_keeps_nan_and_first_writer(tmp_path) -> None:
    store = RunStore(":memory:")
    rec = EvalResult(fingerprint="abc", status=Status.OK, scores={"f_perf_adj": 0.25,
                     "f_gen_adj": math.nan}, per_seed={"f_perf": [0.2, 0.3]}, seeds=[0, 1],
                     env="pendulum", budget="quick", wall_time=1.5, extra={"x": [1]})
    kw = {"graph_json": sac().to_json(), "env": "pendulum", "seeds": [0, 1], "budget": "quick",
          "evaluator": "e", "phase": "train", "generation": 2, "source": "evaluated"}
    store.put_evaluation("k", rec, **kw)
    store.put_evaluation("k", EvalResult.failure(Status.ERROR, "later"), **kw)
    got = store.get_evaluation("k")
    assert got is not None and got.generation == 2 and got.source == "evaluated"
    assert got.record.scores["f_perf_adj"] == 0.25 and math.isnan(got.record.scores["f_gen_adj"])
    assert got.record.per_seed == rec.per_seed and got.record.status is Status.OK
    assert got.graph_json == sac().to_json()
    assert store.count_evaluations() == 1 and store.get_evaluation("missing") is None


def _fill(store: RunStore, tag: str) -> None:
    """One evaluation and one checkpoint, with a graph, a record and an RNG state."""
    graph = mutate(sac(), random.Random(tag)).to_json()
    rec = EvalResult(fingerprint=tag, status=Status.OK, scores={"f_perf_adj": 0.5},
                     per_seed={"f_perf": [0.5]}, seeds=[0], env="pendulum", budget="quick")
    store.put_evaluation(tag, rec, graph_json=graph, env="pendulum", seeds=[0],
                         budget="quick", evaluator="e", phase="train", generation=0,
                         source="evaluated")
    state = rng_state_to_json(random.Random(tag).getstate())
    store.save_generation(store.count_evaluations(), {"population": [Member(
        graph_json=graph, key=tag)]}, state, {"gen": 0})


def _view(store: RunStore) -> list[object]:
    """Everything a reader gets back from a store."""
    gens = range((store.last_generation() or 0) + 1)
    return ([(e.key, e.graph_json, e.record.to_dict()) for e in store.evaluations()]
            + [(store.members(g, "population"), store.rng_state(g)) for g in gens])


def _kinds(store: RunStore) -> set[str]:
    return {type(v).__name__ for table, column in PACKED
            for (v,) in store.db.execute(f"SELECT {column} FROM {table}").fetchall()}


def test_a_store_replaced_under_its_writer_is_rescued_and_not_written(tmp_path) -> None:
    """git stash / checkout of a tracked store writes a new file under a live writer, which
    SQLite would go on writing unseen (the unlinked file): the writer saves what it has beside
    it and refuses, in one line, to write more."""
    path = tmp_path / "run" / "run.sqlite"
    store = RunStore.create(path.parent, {"population": 4})
    _fill(store, "a")
    stale = tmp_path / "stale.sqlite"
    stale.write_bytes(path.read_bytes())  # as git would: the file's bytes without its WAL
    os.replace(stale, path)  # a new file (inode) at the store's path
    with pytest.raises(StoreError, match="was replaced or deleted while this run wrote it"):
        _fill(store, "b")
    with pytest.raises(StoreError, match="replaced or deleted"):  # still refused, one rescue
        store.set_meta("x", 1)
    (rescue,) = path.parent.glob("run.rescued-*.sqlite")
    with RunStore.create(tmp_path / "ref", {"population": 4}) as ref:
        _fill(ref, "a")
        with RunStore(rescue, create=False) as saved:
            assert _view(saved) == _view(ref) and saved.config == {"population": 4}
    store.close()
    path.unlink()
    with RunStore.create(path.parent, {}) as fresh:  # a store that is not replaced writes on
        _fill(fresh, "c")


def test_packed_columns_plain_stores_and_upgrade(tmp_path) -> None:
    """New stores pack graphs, records and RNG states (BLOBs); a metapg-run/1 store keeps
    being written as text, reads the same, and `upgrade` packs it in place, smaller; imports
    between the two formats repack each row as the importing store writes."""
    with RunStore.create(tmp_path / "new", {}) as new:
        _fill(new, "a")
        assert new.packed and _kinds(new) == {"bytes"}
    with RunStore.create(tmp_path / "old", {}) as old:
        old.set_meta("format", PLAIN_FORMAT)
    with RunStore.open(tmp_path / "old") as old:
        assert not old.packed
        for i in range(40):
            _fill(old, f"o{i}")
        assert _kinds(old) == {"str"}
        with RunStore.open(tmp_path / "new", readonly=True) as other:
            old.import_evaluations(other)
        assert _kinds(old) == {"str"} and old.count_evaluations() == 41
        before = _view(old)
    with RunStore.create(tmp_path / "mix", {}) as mix:
        with RunStore.open(tmp_path / "old", readonly=True) as other:
            mix.import_evaluations(other)
        assert [(e.key, e.graph_json) for e in mix.evaluations()] == [
            (k, g) for k, g, _ in before[:41]] and _kinds(mix) == {"bytes"}
    size = (tmp_path / "old" / "run.sqlite").stat().st_size
    with RunStore.open(tmp_path / "old") as old:
        assert old.upgrade() and not old.upgrade()
        assert old.get_meta("format") == FORMAT and _kinds(old) == {"bytes"}
        assert _view(old) == before
        _fill(old, "after")
        assert _kinds(old) == {"bytes"}
    assert (tmp_path / "old" / "run.sqlite").stat().st_size < size
    with RunStore.open(tmp_path / "new") as new:
        new.db.execute("UPDATE graphs SET json = x'00ff'")
        with pytest.raises(StoreError, match="corrupt.*graph.*does not unpack"):
            list(new.evaluations())
    with RunStore.open(tmp_path / "new") as new:
        new.set_meta("format", "metapg-run/9")
    with pytest.raises(StoreError, match="written by a newer metapg-gp"):
        RunStore.open(tmp_path / "new")


def test_generations_and_rng_state(tmp_path) -> None:
    store = RunStore(tmp_path / "run.sqlite")
    rng = random.Random(5)
    rng.random()
    state = rng_state_to_json(rng.getstate())
    expected = [rng.random() for _ in range(3)]
    members = [Member(graph_json=sac().to_json(), key="a"), Member(graph_json="{}", key="b")]
    store.save_generation(0, {"population": members, "offspring": members[:1]}, state,
                          {"gen": 0, "evals": 2})
    store.save_generation(1, {"population": members[::-1]}, state, {"gen": 1, "evals": 0})
    assert store.last_generation() == 1
    assert [m.key for m in store.members(1, "population")] == ["b", "a"]
    assert store.members(0, "offspring") == members[:1]
    assert [r["gen"] for r in store.logbook()] == [0, 1]
    again = random.Random()
    again.setstate(rng_state_from_json(store.rng_state(0)))
    assert [again.random() for _ in range(3)] == expected
    with pytest.raises(sqlite3.IntegrityError), store.transaction():  # atomic: all or nothing
        store.db.execute("INSERT INTO generations VALUES (7, NULL, '{}', 0)")
        store.db.execute("INSERT INTO generations VALUES (7, NULL, '{}', 0)")
    assert store.last_generation() == 1


class CountingMap:
    """A ``toolbox.map`` that counts the tasks it runs."""

    def __init__(self) -> None:
        self.tasks: list = []

    def __call__(self, fn, items, **kw):
        items = list(items)
        self.tasks += items
        return SerialBackend().map(fn, items, **kw)


def _graphs(n: int) -> list:
    rng = random.Random(2)
    base = pad(sac(), rng)
    return [mutate(base, rng) for _ in range(n)]


def test_cache_invalid_duplicates_and_generations() -> None:
    store, counting = RunStore(":memory:"), CountingMap()
    engine = CachedEvaluation(SPEC, store=store, map=counting)
    b = GraphBuilder()
    dead = b.build(b.op("mean_all", b.r), b.op("mean_all", b.r))  # no learning signal
    padded = [pad(sac(), random.Random(i)) for i in range(3)]   # same fingerprint
    out = engine([*padded, dead], generation=0)
    assert [o.source for o in out] == ["evaluated", "cache", "cache", "invalid"]
    assert out[3].record.status is Status.NO_LEARNING_SIGNAL
    assert len(counting.tasks) == 1, "invalid graphs and duplicates never train"
    assert out[0].record.scores == out[1].record.scores
    again = engine([padded[0], dead], generation=1)
    assert [o.source for o in again] == ["cache", "invalid"] and len(counting.tasks) == 1
    # a re-run of generation 0 (a resume) counts its finished evaluation as an evaluation
    assert engine(padded[:1], generation=0)[0].source == "evaluated"
    # ... once: a later batch of the same generation (Q_0 after P_0) gets a cache hit
    assert engine(padded[:1], generation=0)[0].source == "cache"
    fresh = CachedEvaluation(SPEC, store=store, map=counting)
    assert fresh(padded[:1], generation=0, count=False)[0].source == "evaluated"
    assert fresh(padded[:1], generation=0)[0].source == "evaluated", "a look-up counts nothing"
    assert len(counting.tasks) == 1


def test_cache_across_stores_and_merge_import(tmp_path) -> None:
    graphs = _graphs(4)
    with RunStore.create(tmp_path / "a", {"x": 1}) as a:
        CachedEvaluation(SPEC, store=a, map=SerialBackend().map)(graphs)
        n_a = a.count_evaluations()
    counting = CountingMap()
    with RunStore.create(tmp_path / "b", {"x": 1}) as b:
        engine = CachedEvaluation(SPEC, store=b, map=counting,
                                  cache_from=[str(tmp_path / "a")])
        out = engine(graphs)
        assert not counting.tasks and all(o.source in ("cache", "invalid") for o in out)
        assert b.count_evaluations() == n_a
        assert {ev.source for ev in b.evaluations()} <= {"imported", "invalid"}
        other_seeds = EvalSpec(env="pendulum", seeds=(1000,), budget="quick",
                               evaluator=SURROGATE_EVALUATOR, phase="validate")
        CachedEvaluation(other_seeds, store=b, map=counting)(graphs[:1])
        assert len(counting.tasks) == 1, "other seeds are another key"
    with RunStore.create(tmp_path / "c", {"x": 1}) as c, RunStore.open(tmp_path / "b") as b:
        assert c.import_evaluations(b) == b.count_evaluations()
        assert c.import_evaluations(b) == 0


def test_worker_failure_becomes_a_record() -> None:
    def broken_map(fn, items, *, on_result=None, on_error=None):
        out = []
        for i, item in enumerate(items):
            r = on_error(item, RuntimeError("segfault"))
            on_result(i, r)
            out.append(r)
        return out

    store = RunStore(":memory:")
    out = CachedEvaluation(SPEC, store=store, map=broken_map)([sac()])
    assert out[0].record.status is Status.ERROR and "worker died" in out[0].record.error
    assert json.loads(unpack(store.db.execute("SELECT record FROM evaluations").fetchone()[0]))


def test_run_task_never_raises() -> None:
    bad = run_task(EvalTask(graph_json="{", env="pendulum", seeds=(0,), budget="quick",
                            evaluator=SURROGATE_EVALUATOR))
    assert bad.status is Status.ERROR and "malformed graph JSON" in bad.error
    missing = run_task(EvalTask(graph_json=sac().to_json(), env="pendulum", seeds=(0,),
                                budget="quick", evaluator="nowhere.module:evaluate"))
    assert missing.status is Status.ERROR and "cannot be loaded" in missing.error
