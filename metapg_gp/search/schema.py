"""The run store's on-disk format (``metapg-run/1``): the tables of ``run.sqlite``.

- ``meta``: key -> JSON value: ``format`` (:data:`FORMAT`), the run ``config``, the
  ``validation`` and ``tests`` entries of the phases, ``merged_from`` for a merge of runs, a
  tuning's ``batch``.
- ``graphs``: a graph's JSON by its content hash (:func:`~metapg_gp.search.keys.graph_hash`).
- ``evaluations``: one row per evaluation key (:func:`~metapg_gp.search.keys.eval_key`, or
  ``invalid:<graph hash>``): its parts, the phase, the generation and source that produced it,
  the graph evaluated, the status, scores and per-seed raw scores, wall time, error text, the
  whole record as JSON and the commit time.
- ``individuals``: the members of each checkpoint by role (``population``, ``offspring``,
  ``front``) and position: a graph hash and an evaluation key.
- ``generations``: one row per checkpoint: the driver's ``random.Random`` state as JSON, the
  logbook row and the commit time.

Changing a table changes :data:`FORMAT`: stores written before must still open.
"""

from __future__ import annotations

FORMAT = "metapg-run/1"

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS graphs (hash TEXT PRIMARY KEY, json TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS evaluations (
    key TEXT PRIMARY KEY, fingerprint TEXT, env TEXT NOT NULL, seeds TEXT NOT NULL,
    budget TEXT NOT NULL, evaluator TEXT NOT NULL, phase TEXT NOT NULL,
    generation INTEGER NOT NULL, source TEXT NOT NULL, graph TEXT NOT NULL,
    status TEXT NOT NULL, scores TEXT NOT NULL, per_seed TEXT NOT NULL, wall_time REAL,
    error TEXT, record TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS individuals (
    generation INTEGER NOT NULL, role TEXT NOT NULL, position INTEGER NOT NULL,
    graph TEXT NOT NULL, key TEXT NOT NULL, PRIMARY KEY (generation, role, position));
CREATE TABLE IF NOT EXISTS generations (
    generation INTEGER PRIMARY KEY, rng TEXT, logbook TEXT NOT NULL, created REAL NOT NULL);
"""
"""The tables, created when missing (a fresh store)."""

TABLES = ("meta", "graphs", "evaluations", "individuals", "generations")
"""Every table a complete store holds."""

__all__ = ["FORMAT", "SCHEMA", "TABLES"]
