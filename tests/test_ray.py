"""Workers that die: a Ray local cluster re-runs the task (max_retries); the process pool is
rebuilt and the unfinished tasks resubmitted; past the retries a stand-in record is made."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from metapg_gp.scoring.records import Status
from metapg_gp.search.backends import ProcessBackend, RayBackend
from metapg_gp.search.config import SURROGATE_EVALUATOR
from metapg_gp.search.tasks import EvalTask, run_task
from metapg_gp.zoo import sac

ray = pytest.importorskip("ray")
# the workers cannot import this test module: ship its functions by value
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _die_once_then_evaluate(marker: Path, task: EvalTask):
    """First attempt: leave a marker and SIGKILL the worker; a retry evaluates normally."""
    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return run_task(task)


@pytest.mark.slow
def test_ray_retries_a_killed_worker(tmp_path: Path) -> None:
    from functools import partial

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    backend = RayBackend(max_retries=2)
    try:
        task = EvalTask(graph_json=sac().to_json(), env="pendulum", seeds=(0, 1),
                        budget="quick", evaluator=SURROGATE_EVALUATOR)
        seen: list[int] = []
        out = backend.map(partial(_die_once_then_evaluate, tmp_path / "marker"), [task, task],
                          on_result=lambda i, r: seen.append(i))
        assert (tmp_path / "marker").exists(), "the first attempt ran and killed its worker"
        assert all(r.status is Status.OK for r in out) and sorted(seen) == [0, 1]
        assert out[0].scores == run_task(task).scores
    finally:
        backend.close()
        ray.shutdown()


@pytest.mark.slow
def test_ray_backend_runs_an_evolution(tmp_path: Path) -> None:
    from metapg_gp.search.config import EvolutionConfig
    from metapg_gp.search.evolve import Evolution
    from metapg_gp.search.schedule import AsyncEvolution

    cfg = EvolutionConfig(population=4, generations=1, evaluator=SURROGATE_EVALUATOR, seed=2)
    asyn = cfg.with_(schedule="async")
    with RayBackend(2) as backend:
        res = Evolution(cfg, backend=backend).run()
        res_async = AsyncEvolution(asyn, backend=backend).run()  # one worker per CPU busy
    serial = Evolution(cfg).run()
    assert not ray.is_initialized(), "a backend that started Ray shuts it down"
    assert [i.key for i in res.front] == [i.key for i in serial.front]
    assert len(res_async.population) == 4 and res_async.generation == 1 and res_async.front


def _always_die(task: EvalTask):
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.slow
def test_process_pool_resubmits_after_a_worker_dies(tmp_path: Path) -> None:
    from functools import partial

    task = EvalTask(graph_json=sac().to_json(), env="pendulum", seeds=(0,), budget="quick",
                    evaluator=SURROGATE_EVALUATOR)
    with ProcessBackend(2, max_retries=1) as backend:
        out = backend.map(partial(_die_once_then_evaluate, tmp_path / "marker"), [task] * 3)
    assert (tmp_path / "marker").exists() and all(r.status is Status.OK for r in out)
    with ProcessBackend(1, max_retries=0) as backend:
        out = backend.map(_always_die, [task], on_error=lambda item, exc: "stand-in")
    assert out == ["stand-in"]
