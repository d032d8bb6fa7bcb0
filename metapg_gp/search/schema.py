"""The run store's on-disk format (``metapg-run/2``): the tables of ``run.sqlite``.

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

The three bulky JSON columns (``graphs.json``, ``evaluations.record``, ``generations.rng``)
are *packed*: in format ``metapg-run/2`` each holds its UTF-8 JSON compressed with zlib, as a
BLOB (:func:`pack`); in ``metapg-run/1`` they held the JSON text. A graph's JSON is ~2 KB and
compresses ~4.5x, so a row no longer takes a page of its own (a 364-graph store's ``graphs``
table: 1.5 MiB as text). :func:`unpack` reads either, value by value, so a store with both
(a /2 store that imported /1 rows) reads as one. A /1 store keeps being written as /1, so
that code older than /2 can still resume it; ``RunStore.upgrade`` packs one in place.

Changing a table changes :data:`FORMAT`: stores written before must still open.
"""

from __future__ import annotations

import zlib

FORMAT = "metapg-run/2"
"""The format new stores are written in."""

PLAIN_FORMAT = "metapg-run/1"
"""The format before packed columns: read, and written as it was when resumed."""

PACKED = (("graphs", "json"), ("evaluations", "record"), ("generations", "rng"))
"""The packed columns: (table, column)."""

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



def pack(text: str | None, packed: bool) -> str | bytes | None:
    """A packed column's stored value: zlib-compressed UTF-8 when ``packed``, else the text."""
    if text is None or not packed:
        return text
    return zlib.compress(text.encode("utf-8"), 6)


def unpack(value: str | bytes | None) -> str | None:
    """The text of a packed column's value, packed (bytes) or plain (str).

    Raises:
        ValueError: when packed bytes do not decompress to UTF-8 (a corrupt row).
    """
    if value is None or isinstance(value, str):
        return value
    try:
        return zlib.decompress(value).decode("utf-8")
    except (zlib.error, UnicodeDecodeError) as exc:
        raise ValueError(f"a packed column does not unpack ({exc})") from None


__all__ = ["FORMAT", "PACKED", "PLAIN_FORMAT", "SCHEMA", "TABLES", "pack", "unpack"]
