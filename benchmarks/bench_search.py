"""Search at scale: generational vs asynchronous NSGA-II, and NSGA-II against simpler searches.

Run: ``python benchmarks/bench_search.py`` or ``metapg bench search`` (``--part schedules``,
``ray`` or ``methods``; ``--out DIR`` writes the tables, JSON and plots there).

# what is measured
Every figure is taken over the same window of wall time for both schedules, from the run's
start: a run stops at its first generation boundary after the window (the async one then lets
its offspring in flight finish), and what happens after the window is not counted.
Evaluations are those that *finished* inside it, counted as full evaluations, hurdle
rejections and failures apart; utilization is the workers' busy time (each record's
``busy`` interval) clipped to the window over (window x workers), exact and never above 100 %
(:mod:`metapg_gp.search.busy`); hypervolume (reference 0, 0) is the front's at the last
logbook row inside the window; ``new/row`` is the number of trained (not cached, not invalid)
candidates per logbook row, i.e. per generation for the generational schedule.

- ``schedules``: the quick Pendulum preset (real ``evaluate``) on the process backend with
  ``workers`` workers, the paper's generational Algorithm 1 against ``--schedule async``.
- ``ray``: a Ray local cluster of ``ray_workers`` workers and a stand-in evaluator
  (``metapg_gp.scoring.surrogate:mixed_evaluate``) whose durations follow a measured mix of
  hurdle rejections and full evaluations (``mix``: rejection fraction, seconds of a
  rejection, seconds of a full evaluation; the time is slept, so 8 workers fit on 2 cores),
  for each of ``ray_populations``, after an untimed 20 s warm-up that starts Ray's worker
  processes. The driver (mutation, fingerprints, selection: ~10 ms per offspring) needs a
  free core: on a loaded machine it, not the schedule, sets the rate.
- ``methods``: on the quick Pendulum preset, NSGA-II (generational, the paper's), NSGA-II with
  ``--remutate`` (an offspring whose fingerprint is already in the population is mutated again, up
  to ``remutate`` times), NSGA-II with the operators of Cartesian GP practice (``nsga2-cgp``:
  ``mutation="active"``, ``selection="distinct"``), the same with half the offspring made by cone
  crossover (``nsga2-cx``, ``crossover=0.5``), and the schedules of
  :mod:`metapg_gp.search.baselines`: random search (independent App. B mutants of the padded SAC
  warm start, no selection) and regularized evolution (Real et al. 2019, the predecessor's method,
  Co-Reyes et al. 2021: aging population, tournaments of ``--tournament`` (the config's
  ``sample``) on the sum of the two objectives, oldest removed; batched by ``population``
  children), ``repeats`` runs each of ``evaluations`` trained evaluations: the front's hypervolume
  against trained evaluations, mean and range over repeats; each method's training CPU-hours per
  run, new graphs per generation and share of clone offspring; the plot against trained
  evaluations and against CPU-hours. A front found on S_train can be partly seed noise
  (``docs/results/proxy/README.md``: among losses that learn, Pendulum's differences are of the
  size of seed noise), so each finished run's front is also re-scored on S_valid at the same
  budget (``metapg validate``, ``--held-out``; warm-start SAC beside it on the same seeds): the
  held-out hypervolume of the validated front is the figure that cannot be won by fitting
  S_train's noise. A generational run ends its last generation past ``--evaluations``, so the
  front of each run's first ``--evaluations`` trainings is re-scored too (``metapg validate
  --at``): the comparison at equal budgets. ``--methods`` picks some; ``--run-dir`` keeps every
  run's store, so a killed benchmark resumes (a finished run is read back, a killed one continues
  after its last finished generation).
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.settings import command, parse_settings


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    part: str = ""
    """schedules, ray or methods (empty: all)"""
    minutes: float = 8.0
    """wall time per schedule (schedules part)"""
    workers: int = 2
    """process-backend workers (schedules and methods parts)"""
    population: int = 12
    """NSGA-II population (and regularized evolution's batch of children)"""
    seed: int = 0
    """run seed (repeat k of the methods part uses seed + k)"""
    ray_workers: int = 8
    """Ray workers (ray part)"""
    ray_populations: tuple[int, ...] = (12, 100, 1000)
    """populations of the ray part, each run with both schedules"""
    ray_minutes: tuple[float, ...] = (1.5, 3.0, 6.0)
    """wall time per schedule (ray part): one value, or one per population"""
    mix: str = "0.77,0.6,6.0"
    """rejection fraction, seconds per rejection, seconds per full evaluation (ray part)"""
    repeats: int = 3
    """runs per method (methods part)"""
    evaluations: int = 40
    """trained evaluations per run (methods part)"""
    tournament: int = 4
    """regularized evolution's tournament size (methods part; the config's ``sample``)"""
    remutate: int = 3
    """re-mutation tries of the nsga2-remutate method (methods part)"""
    methods: str = ""
    """comma-separated methods of the methods part (empty: all)"""
    run_dir: str = ""
    """methods part: keep each run's store in RUN_DIR/METHOD-rK; a finished run is read back,
    a killed one continues after its last finished generation (empty: temporary stores)"""
    evaluator: str = ""
    """evaluator import path, schedules and methods parts (empty: the real evaluate)"""
    held_out: bool = True
    """methods part: re-score each finished run's front on S_valid (metapg validate)"""
    out: str = ""
    """folder for the tables, JSON and plots (empty: print only)"""


PARTS = ("schedules", "ray", "methods")


class _WallClock:
    """Stops a run at its first generation boundary after ``seconds``."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.start = time.monotonic()

    def on_start(self, evo: Any) -> None:
        self.start = time.monotonic()

    def on_record(self, evo: Any, outcome: Any) -> None:
        if time.monotonic() - self.start > self.seconds:
            evo.request_stop()

    def on_generation(self, evo: Any, record: dict[str, Any]) -> None:
        self.on_record(evo, None)

    def on_end(self, evo: Any) -> None:
        pass


def _open_ended(preset: Any, **overrides: Any) -> Any:
    """``preset``'s config with ``overrides`` and no generation limit: a run ends at its wall
    time or evaluation budget (``Preset.config`` ignores ``generations=None`` and would keep
    the preset's 5 generations)."""
    return preset.config(**overrides).with_(generations=None)


def _run(config: Any, backend: Any, seconds: float | None = None) -> dict[str, Any]:
    from metapg_gp.search.busy import record_interval
    from metapg_gp.search.schedule import loop_class
    from metapg_gp.search.store import RunStore

    with tempfile.TemporaryDirectory() as d:
        store = RunStore.create(Path(d) / "run", config.to_dict())
        callbacks: list[Any] = [] if seconds is None else [_WallClock(seconds)]  # duck-typed
        loop = loop_class(config)(config, store=store, backend=backend, callbacks=callbacks)
        began, start = time.time(), time.monotonic()
        loop.run()
        wall = time.monotonic() - start
        log = store.logbook()
        evaluations = [{"status": e.record.status.value, "busy": interval}
                       for e in store.evaluations()
                       if (interval := record_interval(e.record.extra)) is not None]
        store.close()
    return {"wall_s": wall, "log": log, "workers": backend.workers_count, "began": began,
            "evaluations": evaluations}


def _summary(res: dict[str, Any], window_s: float) -> dict[str, Any]:
    """The run over its first ``window_s`` wall-seconds: evaluations that finished inside,
    full evaluations and hurdle rejections apart, exact utilization (busy intervals clipped to
    the window, :mod:`metapg_gp.search.busy`), the front's hypervolume at the last logbook row
    inside, and the trained evaluations per logbook row (per generation for the generational
    schedule, per ``population`` completions for the asynchronous one)."""
    from metapg_gp.search.busy import utilization
    from metapg_gp.status import Status

    start, end = res["began"], res["began"] + window_s
    done = [e for e in res["evaluations"] if e["busy"][1] <= end]
    hurdle = sum(e["status"] == Status.HURDLE_FAILED.value for e in done)
    failed = sum(e["status"] not in (Status.OK.value, Status.HURDLE_FAILED.value)
                 for e in done)
    elapsed, hv, rows = 0.0, 0.0, []
    for r in res["log"]:
        elapsed += r["wall_s"]
        if elapsed <= window_s:
            hv = r["hypervolume"]
            rows.append(r["evals"])
    return {"window_s": window_s, "evaluations": len(done), "full": len(done) - hurdle - failed,
            "hurdle": hurdle, "failed": failed, "evals_per_wall_hour": len(done) / window_s * 3600,
            "utilization": utilization([e["busy"] for e in res["evaluations"]], start, end,
                                       res["workers"]),
            "hypervolume": hv, "rows": len(rows),
            "new_per_row": sum(rows) / len(rows) if rows else 0.0, "wall_s": res["wall_s"]}


def bench_schedules(args: Args) -> dict[str, Any]:
    from metapg_gp.search.backends import ProcessBackend
    from metapg_gp.search.presets import get_preset

    out = {}
    for schedule in ("generational", "async"):
        cfg = _open_ended(get_preset("pendulum-quick"),
            seed=args.seed, population=args.population,
            max_evaluations=100_000, schedule=schedule, evaluator=args.evaluator or None)
        with ProcessBackend(args.workers) as backend:
            out[schedule] = _run(cfg, backend, args.minutes * 60)
    return {k: {**_summary(v, args.minutes * 60), "log": v["log"],
                "intervals": v["evaluations"]} for k, v in out.items()}


def bench_ray(args: Args) -> dict[str, Any]:
    from metapg_gp.scoring.surrogate import MIX_VAR
    from metapg_gp.search.backends import RayBackend
    from metapg_gp.search.presets import get_preset

    if len(args.ray_minutes) not in (1, len(args.ray_populations)):
        raise SystemExit("--ray-minutes takes one value, or one per --ray-populations value")
    minutes = (args.ray_minutes * len(args.ray_populations) if len(args.ray_minutes) == 1
               else args.ray_minutes)
    os.environ[MIX_VAR] = args.mix  # read by the workers of the local cluster
    out: dict[str, Any] = {}
    with RayBackend(args.ray_workers) as backend:
        # warm-up, not timed: Ray starts its worker processes (each imports torch) on first use
        warm = _open_ended(get_preset("pendulum-quick"),
            seed=args.seed + 1, population=args.ray_populations[0],
            max_evaluations=100_000, schedule="async",
            evaluator="metapg_gp.scoring.surrogate:mixed_evaluate")
        _run(warm, backend, 20.0)
        for population, window in zip(args.ray_populations, minutes, strict=True):
            part = {}
            for schedule in ("generational", "async"):
                cfg = _open_ended(get_preset("pendulum-quick"),
                    seed=args.seed, population=population,
                    max_evaluations=1_000_000, schedule=schedule,
                    evaluator="metapg_gp.scoring.surrogate:mixed_evaluate")
                res = _run(cfg, backend, window * 60)
                part[schedule] = {**_summary(res, window * 60), "log": res["log"]}
            out[str(population)] = part
    return out


# ---------------------------------------------------------------------------- methods
METHODS: dict[str, dict[str, Any]] = {
    "nsga2": {}, "nsga2-remutate": {}, "nsga2-cgp": {"mutation": "active", "selection": "distinct"},
    "nsga2-cx": {"mutation": "active", "selection": "distinct", "crossover": 0.5},
    "random": {"schedule": "random"}, "regularized": {"schedule": "regularized"}}
"""Each method's config fields (:mod:`metapg_gp.search.baselines` for ``random`` and
``regularized``; nsga2-cgp: the operators of Cartesian GP practice, nsga2-cx: and half the
offspring by cone crossover; nsga2-remutate: ``--remutate``)."""


def bench_methods(args: Args) -> dict[str, Any]:
    from metapg_gp.search.backends import ProcessBackend
    from metapg_gp.search.presets import get_preset

    chosen = [m.strip() for m in args.methods.split(",") if m.strip()] or list(METHODS)
    unknown = [m for m in chosen if m not in METHODS]
    if unknown:
        raise SystemExit(f"unknown method {unknown[0]!r}; expected one of: {', '.join(METHODS)}")
    out: dict[str, list[dict[str, Any]]] = {m: [] for m in chosen}
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(args.run_dir or scratch)
        for repeat in range(args.repeats):
            for name in chosen:
                cfg = _open_ended(get_preset("pendulum-quick"),
                    seed=args.seed + repeat, population=args.population,
                    max_evaluations=args.evaluations, evaluator=args.evaluator or None,
                    remutate=args.remutate if name == "nsga2-remutate" else 0,
                    **({"sample": args.tournament} if name == "regularized" else {}),
                    **METHODS[name])
                random.seed(repeat)
                store_dir = root / f"{name}-r{repeat}"
                with ProcessBackend(args.workers) as backend:
                    res = method_run(cfg, backend, store_dir)
                    if args.held_out:
                        res = {**res, "held_out": held_out(store_dir, backend,
                                                           args.evaluations)}
                out[name].append(res)
    return out


def held_out(store_dir: Path, backend: Any, budget: int) -> dict[str, Any]:
    """Meta-validation of a finished run on S_valid at the run's budget (cached in its store,
    so a second call trains nothing), twice: its final front (``final``; a generation may
    end past ``budget``) and the front of its first ``budget`` trainings (``at_budget``:
    every method at the same number of trainings). Each: the front's S_train hypervolume,
    the validated front's hypervolume and best scores, warm-start SAC's on the same seeds."""
    from metapg_gp.search.phases import validate

    final = _validated(store_dir, validate(store_dir, backend=backend), None)
    at = _validated(store_dir, validate(store_dir, at=budget, backend=backend), budget)
    return {"final": final, "at_budget": at}


def _validated(store_dir: Path, entry: dict[str, Any], budget: int | None) -> dict[str, Any]:
    """The summary of ``held_out`` for the validation ``entry`` just stored."""
    from metapg_gp.search.nsga import hypervolume, objective_values
    from metapg_gp.search.results import RunView
    from metapg_gp.search.store import RunStore

    with RunStore.open(store_dir, readonly=True) as store:
        view = RunView(store)
        objectives = view.config.objectives
        weights = [w for _, w in objectives]
        spent = sum(r["evals"] for r in store.logbook())
        trained = view.evo.front if budget is None else view.evo.front_at(budget)
        values = [objective_values(m.validation, objectives) for m in view.members
                  if m.validation is not None]
        ref = view.reference.validation if view.reference is not None else None
        return {"seeds": entry["seeds"], "validated": len(view.validated),
                "evals": spent if budget is None else min(spent, budget),
                "train_hypervolume": hypervolume([i.fitness.values for i in trained], weights),
                "front": len(values), "hypervolume": hypervolume(values, weights),
                "best": {n: max((v[i] for v in values), default=float("nan"))
                         for i, (n, _) in enumerate(objectives)},
                "warm_start": ({n: ref.scores.get(n, float("nan")) for n, _ in objectives}
                               if ref is not None else None)}


def method_run(config: Any, backend: Any, store_dir: Path | None,
               callbacks: Sequence[Any] = ()) -> dict[str, Any]:
    """One run of a method: its logbook and wall time. With ``store_dir`` the run's store
    stays there and its result in ``result.json``: a finished run is read back, a killed one
    continues after its last finished generation (one killed inside generation 0 starts over,
    so that no evaluation is counted as a cache hit of its own earlier try)."""
    import shutil

    from metapg_gp.search.schedule import loop_class
    from metapg_gp.search.store import RunStore

    if store_dir is None:
        res = _run(config, backend)
        return {"log": res["log"], "wall_s": res["wall_s"]}
    done = store_dir / "result.json"
    if done.exists():
        return dict(json.loads(done.read_text()))
    if (store_dir / "run.sqlite").exists():
        with RunStore.open(store_dir) as old:
            started = old.last_generation() is not None
        if not started:
            shutil.rmtree(store_dir)
    fresh = not (store_dir / "run.sqlite").exists()
    store = RunStore.create(store_dir, config.to_dict()) if fresh else RunStore.open(store_dir)
    with store:
        loop = loop_class(config)(config, store=store, backend=backend, callbacks=callbacks)
        loop.restore()
        loop.run()
        log = store.logbook()
    res = {"log": log, "wall_s": sum(float(r.get("wall_s") or 0.0) for r in log)}
    done.write_text(json.dumps(res) + "\n")
    return res


def _hv_at(log: list[dict[str, Any]], evals: float) -> float:
    total, hv = 0.0, 0.0
    for r in log:
        total += r["evals"]
        if total <= evals:
            hv = r["hypervolume"]
    return hv


def _schedule_lines(g: dict[str, Any], a: dict[str, Any]) -> list[str]:
    lines = [f"{'schedule':<14}{'evals':>7}{'full':>6}{'hurdle':>8}{'evals/wall-h':>14}"
             f"{'utilization':>13}{'new/row':>9}{'hypervolume':>13}"]
    for k, r in (("generational", g), ("async", a)):
        lines.append(f"{k:<14}{r['evaluations']:>7.0f}{r['full']:>6}{r['hurdle']:>8}"
                     f"{r['evals_per_wall_hour']:>14.0f}{100 * r['utilization']:>12.1f}%"
                     f"{r['new_per_row']:>9.1f}{r['hypervolume']:>13.4f}")
    ratio = a["evals_per_wall_hour"] / max(g["evals_per_wall_hour"], 1e-9)
    full = a["full"] / g["full"] if g["full"] else float("nan")
    lines.append(f"async / generational: {ratio:.2f}x evaluations per wall-hour, "
                 f"{full:.2f}x full evaluations")
    return lines


_LEGEND = ("evals: evaluations finished inside the window (full + hurdle + failed); "
           "utilization: worker busy time clipped to the window / (window x workers), exact; "
           "new/row: trained evaluations per logbook row (a generation; async: per population "
           "completions); hypervolume: the front's at the last logbook row inside the window")


def format_part(name: str, res: dict[str, Any], args: Args) -> str:
    if name == "schedules":
        lines = [f"process backend, {args.workers} workers, quick Pendulum preset, population "
                 f"{args.population}, {args.minutes:g} min each",
                 *_schedule_lines(res["generational"], res["async"]), _LEGEND]
        return "\n".join(lines)
    if name == "ray":
        lines = [f"Ray local cluster, {args.ray_workers} workers, stand-in mix {args.mix} "
                 "(rejection fraction, s per rejection, s per full evaluation)"]
        for population, part in res.items():
            lines.append(f"population {population}, "
                         f"{part['generational']['window_s'] / 60:g} min each")
            lines += _schedule_lines(part["generational"], part["async"])
        lines.append(_LEGEND)
        return "\n".join(lines)
    lines = [f"methods on the quick Pendulum preset, {args.repeats} repeats x "
             f"{args.evaluations} trained evaluations: front hypervolume (reference 0, 0), "
             "mean [min, max] over repeats"]
    marks = sorted({max(1, round(args.evaluations * f)) for f in (0.25, 0.5, 0.75, 1.0)})
    lines.append(f"{'method':<14}" + "".join(f"{'@' + str(m):>24}" for m in marks))
    for method, runs in res.items():
        cells = []
        for m in marks:
            cells.append(_spread([_hv_at(r["log"], m) for r in runs]))
        lines.append(f"{method:<14}" + "".join(f"{c:>24}" for c in cells))
    lines.append(f"{'method':<14}{'CPU-h':>22}{'new graphs/gen':>16}{'clone share':>13}")
    for method, runs in res.items():
        cpu = [sum(float(r.get("cpu_s") or 0.0) for r in run["log"]) / 3600 for run in runs]
        later = [r for run in runs for r in run["log"] if r["gen"] >= 1]
        new = [r["evals"] + r.get("invalid", 0) for r in later]
        made = sum(r["evals"] + r.get("invalid", 0) + r.get("cache_hits", 0) for r in later)
        clones = sum(r.get("cache_hits", 0) for r in later) / made if made else float("nan")
        lines.append(f"{method:<14}{_spread(cpu, 2):>22}"
                     f"{(sum(new) / len(new) if new else float('nan')):>16.1f}"
                     f"{100 * clones:>12.0f}%")
    lines.append("CPU-h: training CPU per run, mean [min, max]; new graphs/gen: offspring not "
                 "seen before (trained or invalid) per generation after the first; clone "
                 "share: offspring answered by the cache")
    held = {m: [r["held_out"] for r in runs if r.get("held_out")] for m, runs in res.items()}
    if any(held.values()):
        lines += ["", "held out on S_valid (metapg validate, same budget), two fronts per run: "
                      "its final front (after its last generation, which may end past the "
                      f"budget) and its front at {args.evaluations} trainings (the first "
                      f"{args.evaluations}: equal budgets; `metapg validate --at`); evals: "
                      "trainings behind the front, mean over repeats; hypervolume of the front "
                      "on S_train and of the validated front on S_valid, mean [min, max] over "
                      "repeats; best f_perf_adj / f_gen_adj of a validated member, mean over "
                      "repeats; warm-start SAC on the same seeds",
                  f"{'method':<16}{'front':<7}{'evals':>7}{'S_train hv':>24}{'S_valid hv':>24}"
                  f"{'best perf':>11}{'best gen':>10}{'SAC perf':>10}{'SAC gen':>9}"]
        for method, runs in held.items():
            for part, label in (("final", "final"), ("at_budget", "@" + str(args.evaluations))):
                lines.append(f"{method:<16}{label:<7}" + _held_row([r[part] for r in runs]))
    return "\n".join(lines)


def _held_row(runs: list[dict[str, Any]]) -> str:
    """One row of the held-out table: means and spreads of ``_validated`` summaries."""
    names = list(runs[0]["best"])
    best = [sum(r["best"][n] for r in runs) / len(runs) for n in names]
    sac = [r["warm_start"] for r in runs if r["warm_start"]]
    sac_mean = [sum(w[n] for w in sac) / len(sac) if sac else float("nan") for n in names]
    return (f"{sum(r['evals'] for r in runs) / len(runs):>7.1f}"
            f"{_spread([r['train_hypervolume'] for r in runs]):>24}"
            f"{_spread([r['hypervolume'] for r in runs]):>24}"
            f"{best[0]:>11.3f}{best[1]:>10.3f}{sac_mean[0]:>10.3f}{sac_mean[1]:>9.3f}")


def _spread(xs: list[float], digits: int = 4) -> str:
    """``mean [min, max]`` of ``xs``."""
    if not xs:
        return "n/a"
    return f"{sum(xs) / len(xs):.{digits}f} [{min(xs):.{digits}f}, {max(xs):.{digits}f}]"


def _plot_methods(res: dict[str, Any], path: Path, args: Args) -> Path:
    import numpy as np

    from metapg_gp.reports.plots import new_figure, save_figure

    fig = new_figure(1, width=11.0)
    ax = fig.add_subplot(1, 2, 1)
    grid = np.arange(0, args.evaluations + 1)
    for i, (method, runs) in enumerate(res.items()):
        curves = np.array([[_hv_at(r["log"], float(x)) for x in grid] for r in runs])
        ax.plot(grid, curves.mean(axis=0), color=f"C{i}", lw=1.5,
                label=f"{method} (mean of {len(runs)})")
        ax.fill_between(grid, curves.min(axis=0), curves.max(axis=0), color=f"C{i}", alpha=0.15)
    ax.set_xlabel("trained evaluations")
    ax.set_ylabel("front hypervolume (reference 0, 0)")
    ax.set_title("quick Pendulum preset: band = min..max over repeats", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    by_cpu = fig.add_subplot(1, 2, 2)
    for i, (method, runs) in enumerate(res.items()):
        for k, run in enumerate(runs):
            hours = np.cumsum([float(r.get("cpu_s") or 0.0) for r in run["log"]]) / 3600
            by_cpu.step(hours, [r["hypervolume"] for r in run["log"]], where="post",
                        color=f"C{i}", lw=1.0, alpha=0.8, label=method if k == 0 else None)
    by_cpu.set_xlabel("training CPU-hours")
    by_cpu.set_ylabel("front hypervolume")
    by_cpu.set_title("each repeat one line", fontsize=9)
    by_cpu.grid(alpha=0.3)
    by_cpu.legend(fontsize=8)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    args = parse_settings(Args, argv, __doc__)
    if args.part and args.part not in PARTS:
        raise SystemExit(f"--part must be one of {', '.join(PARTS)}, got {args.part!r}")
    fns = {"schedules": bench_schedules, "ray": bench_ray, "methods": bench_methods}
    results: dict[str, Any] = {}
    for name in PARTS:
        if not args.part or args.part == name:
            results[name] = fns[name](args)
            print(format_part(name, results[name], args), flush=True)
    rerun = command("bench_search", args)
    print(f"command: {rerun}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, res in results.items():
            (out / f"search-{name}.json").write_text(json.dumps(res, indent=1) + "\n")
            (out / f"search-{name}.txt").write_text(format_part(name, res, args) +
                                                     f"\ncommand: {rerun}\n")
        if "methods" in results:
            print(f"wrote {_plot_methods(results['methods'], out / 'search-methods.png', args)}")
        if "schedules" in results:
            from metapg_gp.reports.plots import plot_hypervolume

            plot_hypervolume({k: v["log"] for k, v in results["schedules"].items()},
                             out / "search-schedules.png",
                             title=f"quick Pendulum preset, {args.workers} workers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
