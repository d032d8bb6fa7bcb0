"""Worker busy intervals and the utilization they give.

Every evaluation record carries ``extra["busy"] = [start, end]``: the worker's wall-clock
(``time.time()``) seconds around the evaluation (:func:`metapg_gp.search.tasks.run_task`).
Utilization over a window is the busy time *clipped to the window*, summed over evaluations,
divided by ``window x workers``: exact for the evaluations it is given, and never above 1 when
no worker runs two evaluations at once. Crediting a whole evaluation to the window it finishes
in (the earlier reading, CPU-seconds of the finished evaluations / (wall x workers)) can read
above 100 % for a window that an evaluation started before.

On a multi-node cluster the nodes' clocks must agree to a small fraction of an evaluation.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

Interval = Sequence[float]


def busy_seconds(intervals: Iterable[Interval], start: float, end: float) -> float:
    """Seconds of the intervals inside ``[start, end]`` (each interval clipped to it).

    Args:
        intervals: ``(begin, finish)`` pairs, in the same clock as the window.
        start: Window start.
        end: Window end.
    """
    return sum(max(0.0, min(b, end) - max(a, start)) for a, b in intervals)


def utilization(intervals: Iterable[Interval], start: float, end: float, workers: int) -> float:
    """Busy share of ``workers`` over ``[start, end]``: :func:`busy_seconds` / (window x
    workers); 0 for an empty window.

    Args:
        intervals: ``(begin, finish)`` pairs.
        start: Window start.
        end: Window end.
        workers: Workers that could have been busy.
    """
    span = end - start
    if span <= 0 or workers < 1:
        return 0.0
    return busy_seconds(intervals, start, end) / (span * workers)


def record_interval(extra: dict[str, object]) -> tuple[float, float] | None:
    """A record's ``extra["busy"]`` as a pair, or None when it has none (records written
    before the field existed, cache hits)."""
    value = extra.get("busy")
    if isinstance(value, (list, tuple)) and len(value) == 2:
        a, b = value
        if isinstance(a, (int, float)) and isinstance(b, (int, float)):
            return float(a), float(b)
    return None


__all__ = ["busy_seconds", "record_interval", "utilization"]
