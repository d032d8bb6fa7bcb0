"""Where work runs: ``toolbox.map``-compatible serial, process and Ray backends.

docs/design.md "Evaluation backends". A backend runs any picklable callable on any inputs and
knows nothing about what it computes (the evaluation task is :mod:`metapg_gp.search.tasks`); a
callable that is a pure function of its input may be re-run after a worker dies (paper
Sec. 3.3: individuals are evaluated in parallel). Every backend's
``map(fn, items, *, on_result=None, on_error=None)`` returns results in input order and calls
``on_result(index, result)`` as each one finishes, so the driver can commit each result as
soon as it is there. Nothing starts at import: pools and Ray start on first use.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from functools import partial
from typing import Any, Protocol, TypeVar

from metapg_gp.errors import ConfigError

BACKENDS = ("serial", "process", "ray")

T = TypeVar("T")
R = TypeVar("R")
B = TypeVar("B", bound="_Base")
OnResult = Callable[[int, Any], None]
OnError = Callable[[Any, BaseException], Any]


def limit_threads() -> None:
    """Worker initializer: one torch thread per worker (docs/design.md, "Threads and
    performance")."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch
    except ImportError:  # a generic backend can run work that needs no torch
        return
    torch.set_num_threads(1)


class Backend(Protocol):
    """What the evolution needs from a backend (``toolbox.map`` plus a close)."""

    def map(self, fn: Callable[[T], R], items: Iterable[T], *, on_result: OnResult | None = None,
            on_error: OnError | None = None) -> list[R]:
        """``[fn(x) for x in items]`` in input order, computed wherever the backend runs.

        Args:
            fn: A picklable function of one item (an evaluation task runner, any callable).
            items: Its inputs.
            on_result: ``on_result(index, result)`` as each result arrives.
            on_error: ``on_error(item, exc) -> result`` stands in for a task that raised or
                whose worker died past the retries; without it the error propagates.
        """

    def pool(self, fn: Callable[[Any], Any], *, on_error: OnError) -> TaskPool:
        """A pool for one-at-a-time submission (the asynchronous schedule)."""

    @property
    def workers_count(self) -> int:
        """How many tasks run at once."""

    def close(self) -> None: ...

    def __enter__(self) -> Backend: ...

    def __exit__(self, *exc: object) -> None: ...


def _settle(i: int, get: Callable[[], R], item: Any, results: dict[int, R],
            on_result: OnResult | None, on_error: OnError | None) -> None:
    """Store result ``i`` (or ``on_error``'s stand-in when ``get`` raises) and report it."""
    try:
        r = get()
    except BrokenProcessPool:
        raise  # the pool is gone: the process backend resubmits
    except Exception as exc:
        if on_error is None:
            raise
        r = on_error(item, exc)
    results[i] = r
    if on_result is not None:
        on_result(i, r)


class _Base:
    """Context-manager plumbing shared by the backends."""

    def close(self) -> None:
        """Release workers (no-op when none were started)."""

    def __enter__(self: B) -> B:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TaskPool(Protocol):
    """Tasks submitted one at a time and collected as they finish (the asynchronous
    schedule): ``submit`` returns a ticket, ``next_done`` blocks until some task is done and
    returns its ticket and result (``on_error``'s stand-in when the task raised or its worker
    died past the retries)."""

    def submit(self, item: Any) -> int: ...

    def next_done(self) -> tuple[int, Any]: ...

    @property
    def in_flight(self) -> int: ...


class _SerialPool:
    """Runs the oldest submitted task when a result is asked for: deterministic."""

    def __init__(self, fn: Callable[[Any], Any], on_error: OnError) -> None:
        self.fn, self.on_error = fn, on_error
        self._queue: list[tuple[int, Any]] = []
        self._next = 0

    def submit(self, item: Any) -> int:
        self._next += 1
        self._queue.append((self._next, item))
        return self._next

    @property
    def in_flight(self) -> int:
        return len(self._queue)

    def next_done(self) -> tuple[int, Any]:
        ticket, item = self._queue.pop(0)
        try:
            return ticket, self.fn(item)
        except Exception as exc:
            return ticket, self.on_error(item, exc)


class SerialBackend(_Base):
    """Runs every task in the driver process, in order (deterministic; used by tests)."""

    workers_count = 1

    def pool(self, fn: Callable[[Any], Any], *, on_error: OnError) -> TaskPool:
        return _SerialPool(fn, on_error)

    def map(self, fn: Callable[[T], R], items: Iterable[T], *, on_result: OnResult | None = None,
            on_error: OnError | None = None) -> list[R]:
        results: dict[int, R] = {}
        for i, item in enumerate(items):
            _settle(i, partial(fn, item), item, results, on_result, on_error)
        return list(results.values())


class ProcessBackend(_Base):
    """A local pool of spawned worker processes, one torch thread each.

    Args:
        workers: Number of processes (default: the number of CPUs).
        max_retries: Times a batch is resubmitted after a worker process dies.
    """

    def __init__(self, workers: int | None = None, *, max_retries: int = 2) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.max_retries = max_retries
        self._pool: ProcessPoolExecutor | None = None

    @property
    def workers_count(self) -> int:
        return self.workers

    def pool(self, fn: Callable[[Any], Any], *, on_error: OnError) -> TaskPool:
        return _ProcessPool(self, fn, on_error)

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            import multiprocessing

            # spawn: forking a driver that already runs torch threads is unsafe
            self._pool = ProcessPoolExecutor(self.workers, initializer=limit_threads,
                                             mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def map(self, fn: Callable[[T], R], items: Iterable[T], *, on_result: OnResult | None = None,
            on_error: OnError | None = None) -> list[R]:
        items = list(items)
        results: dict[int, R] = {}
        todo = list(range(len(items)))
        for attempt in range(self.max_retries + 1):
            pool = self._executor()
            futures: dict[Future[R], int] = {pool.submit(fn, items[i]): i for i in todo}
            try:
                _drain(futures, results, items, on_result, on_error)
                break
            except BrokenProcessPool as exc:
                self._pool = None  # a worker died: a fresh pool re-runs what did not finish
                todo = [i for i in todo if i not in results]
                if attempt == self.max_retries:
                    if on_error is None:
                        raise
                    for i in todo:
                        results[i] = on_error(items[i], exc)
                        if on_result is not None:
                            on_result(i, results[i])
        return [results[i] for i in range(len(items))]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


class _ProcessPool:
    """Futures of the process backend's pool, collected as they finish; a dead worker makes
    the pool be rebuilt and every unfinished task resubmitted (``max_retries`` times)."""

    def __init__(self, backend: ProcessBackend, fn: Callable[[Any], Any],
                 on_error: OnError) -> None:
        self.backend, self.fn, self.on_error = backend, fn, on_error
        self._items: dict[int, Any] = {}
        self._futures: dict[Future[Any], int] = {}
        self._next = 0
        self._retries = 0

    @property
    def in_flight(self) -> int:
        return len(self._items)

    def submit(self, item: Any) -> int:
        self._next += 1
        self._items[self._next] = item
        self._futures[self.backend._executor().submit(self.fn, item)] = self._next
        return self._next

    def next_done(self) -> tuple[int, Any]:
        while True:
            done, _ = wait(list(self._futures), return_when=FIRST_COMPLETED)
            fut = min(done, key=self._futures.__getitem__)  # the oldest of those done
            ticket = self._futures.pop(fut)
            item = self._items[ticket]
            try:
                result = fut.result()
            except BrokenProcessPool as exc:
                self._futures[fut] = ticket
                if self._retries >= self.backend.max_retries:
                    self._futures.pop(fut)
                    del self._items[ticket]
                    return ticket, self.on_error(item, exc)
                self._retries += 1
                self.backend._pool = None  # a worker died: resubmit what did not finish
                pool = self.backend._executor()
                self._futures = {pool.submit(self.fn, self._items[t]): t
                                 for t in sorted(self._futures.values())}
                continue
            except Exception as exc:
                result = self.on_error(item, exc)
            del self._items[ticket]
            return ticket, result


def _drain(futures: dict[Future[R], int], results: dict[int, R], items: Sequence[Any],
           on_result: OnResult | None, on_error: OnError | None) -> None:
    pending = set(futures)
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for fut in sorted(done, key=futures.__getitem__):
            i = futures[fut]
            _settle(i, fut.result, items[i], results, on_result, on_error)


def _ray_call(fn: Callable[[T], R], item: T) -> R:
    limit_threads()
    return fn(item)


class RayBackend(_Base):
    """Ray tasks with retries: a task whose worker dies is re-run (``max_retries``).

    Args:
        workers: CPUs of the local cluster started when ``address`` is None.
        address: Address of an existing cluster to join (``"auto"``, ``"ray://host:10001"``).
        max_retries: Ray task retries after a worker process dies.
    """

    def __init__(self, workers: int | None = None, *, address: str | None = None,
                 max_retries: int = 3) -> None:
        self.workers = workers
        self.address = address
        self.max_retries = max_retries
        self._started = False
        self._remote: Any = None

    @property
    def workers_count(self) -> int:
        ray = self._ray()
        return int(self.workers or ray.cluster_resources().get("CPU", 1))

    def pool(self, fn: Callable[[Any], Any], *, on_error: OnError) -> TaskPool:
        return _RayPool(self, fn, on_error)

    def _ray(self) -> Any:
        try:
            import ray
        except ImportError:
            raise ConfigError("the ray backend needs the 'ray' extra: pip install "
                             "'metapg-gp[ray]'") from None
        if not ray.is_initialized():
            kw: dict[str, Any] = {"address": self.address, "include_dashboard": False,
                                  "log_to_driver": False}
            if self.address is None:
                kw["num_cpus"] = self.workers or os.cpu_count()
            ray.init(**kw)
            self._started = True
        if self._remote is None:
            self._remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_call)
        return ray

    def map(self, fn: Callable[[T], R], items: Iterable[T], *, on_result: OnResult | None = None,
            on_error: OnError | None = None) -> list[R]:
        ray = self._ray()
        items = list(items)
        refs = [self._remote.remote(fn, item) for item in items]
        index = {ref: i for i, ref in enumerate(refs)}
        results: dict[int, R] = {}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:  # ray.get raises once retries are exhausted
                i = index[ref]
                _settle(i, partial(ray.get, ref), items[i], results, on_result, on_error)
        return [results[i] for i in range(len(items))]

    def close(self) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False
        self._remote = None


class _RayPool:
    """Ray task references collected as they finish (Ray re-runs a task whose worker dies)."""

    def __init__(self, backend: RayBackend, fn: Callable[[Any], Any], on_error: OnError) -> None:
        self.ray = backend._ray()
        self.remote, self.fn, self.on_error = backend._remote, fn, on_error
        self._refs: dict[Any, tuple[int, Any]] = {}
        self._next = 0

    @property
    def in_flight(self) -> int:
        return len(self._refs)

    def submit(self, item: Any) -> int:
        self._next += 1
        self._refs[self.remote.remote(self.fn, item)] = (self._next, item)
        return self._next

    def next_done(self) -> tuple[int, Any]:
        done, _ = self.ray.wait(list(self._refs), num_returns=1)
        ticket, item = self._refs.pop(done[0])
        try:
            return ticket, self.ray.get(done[0])
        except Exception as exc:  # retries exhausted
            return ticket, self.on_error(item, exc)


def make_backend(name: str, *, workers: int | None = None,
                 address: str | None = None) -> Backend:
    """A backend by name (``--backend``).

    Args:
        name: ``serial``, ``process`` or ``ray``.
        workers: Worker processes (process) or local-cluster CPUs (ray).
        address: Ray cluster address; only with ``ray``.

    Raises:
        ConfigError: one line for an unknown name, a worker count below 1 or an address
            without ray.
    """
    if name not in BACKENDS:
        raise ConfigError(f"unknown backend {name!r}; expected one of: {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    if address is not None and name != "ray":
        raise ConfigError(f"--address joins a Ray cluster; it needs --backend ray, not {name!r}")
    if name == "serial":
        return SerialBackend()
    if name == "process":
        return ProcessBackend(workers)
    return RayBackend(workers, address=address)
