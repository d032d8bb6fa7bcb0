"""Reproducing the paper's tables and figures with this code: the reproduction's records
(cells, :mod:`metapg_gp.search.cells`) as tables beside the paper's numbers.

A row of a table gives, over its n seeds (:mod:`metapg_gp.scoring.stats`): the mean of f_perf
and f_gen with its 95 % Student t-interval, their std (``ddof = 0``, the fitness's), the
stability-adjusted scores ``mean - kappa * std`` as point values and rliable's IQM; beside the
paper's value. A row trained on the same seeds as warm-start SAC (row ``sac``) is compared with
it seed by seed: the paired difference of f_perf and of f_gen with its 95 % t-interval and
rliable's probability of improvement. Where the paper says the row lies above (or below) SAC on
the score it was selected for, the verdict reads that paired interval only: *holds*,
*reversed* or *unresolved at n = N*, never the point estimates.

Tables are rebuilt from a cells file (``*-cells.json``, :func:`summary_json`) without training
(:func:`load_cells`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from metapg_gp.errors import ConfigError
from metapg_gp.reports.paper import Reported, paper_row
from metapg_gp.scoring import stats
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.cache import Outcome
from metapg_gp.search.cells import (
    BASELINE_ROWS,
    ProtocolCell,
    Row,
    baseline_rows,
    default_rows,
)
from metapg_gp.status import Status
from metapg_gp.train.numerics import numerics_of

METRICS = ("f_perf", "f_perf_adj", "f_gen", "f_gen_adj")
SCORES = ("f_perf", "f_gen")
REFERENCE = "sac"


@dataclass(frozen=True)
class RowStats:
    """One score of one row over its seeds.

    Args:
        mean: The mean with its 95 % t-interval.
        std: The std over seeds (:data:`~metapg_gp.scoring.stats.STD_DDOF`).
        adjusted: ``mean - kappa * std`` (Eq. 3), a point value at ``mean.n`` seeds.
        iqm: rliable's interquartile mean.
    """

    mean: stats.Interval
    std: float
    adjusted: float
    iqm: float


@dataclass(frozen=True)
class Comparison:
    """One score of a row against warm-start SAC on the same seeds.

    Args:
        diff: The seed-paired difference ``mean(row_s - sac_s)`` with its 95 % t-interval.
        p_improvement: rliable's P(row > SAC).
    """

    diff: stats.Interval
    p_improvement: float


@dataclass
class Cell:
    """A row's evaluation record and the statistics of a table line."""

    row: Row
    record: EvalResult
    paper: Reported | None
    ours: dict[str, RowStats] = field(default_factory=dict)
    """score (``f_perf``, ``f_gen``) -> its statistics over seeds."""


def row_stats(per_seed: Sequence[float], kappa: float) -> RowStats:
    """The statistics of one score over seeds (see :class:`RowStats`)."""
    mean = stats.mean_interval(per_seed)
    sd = stats.std(per_seed)
    return RowStats(mean, sd, mean.value - kappa * sd, stats.iqm(per_seed))


def score_cell(row: Row, record: EvalResult, paper: Reported | None, kappa: float) -> Cell:
    """One table cell: ``record``'s statistics per score beside the paper's row ``paper``."""
    cell = Cell(row, record, paper)
    if not record.status.failed:
        for m in SCORES:
            xs = record.per_seed.get(m)
            if xs:
                cell.ours[m] = row_stats(xs, kappa)
    return cell


def cells(rows: Sequence[Row], outcomes: Sequence[Outcome | EvalResult], env: str,
          kappa: float) -> list[Cell]:
    """Table cells: each row's record (or outcome's) with its statistics and the paper's row."""
    out = []
    for row, o in zip(rows, outcomes, strict=True):
        try:
            paper = paper_row(env, row.paper)
        except ConfigError:
            paper = None
        record = o.record if isinstance(o, Outcome) else o
        out.append(score_cell(row, record, paper, kappa))
    return out


def compare(cell: Cell, reference: Cell | None) -> dict[str, Comparison]:
    """Each score of ``cell`` against ``reference`` paired by seed; empty when either failed,
    ``cell`` is the reference, the two were not trained on the same seeds, or by different
    numerics (:func:`~metapg_gp.train.numerics.numerics_of`: never paired)."""
    if reference is None or cell is reference or cell.record.seeds != reference.record.seeds:
        return {}
    if numerics_of(cell.record.extra) != numerics_of(reference.record.extra):
        return {}
    out = {}
    for m in SCORES:
        if m in cell.ours and m in reference.ours:
            x, y = cell.record.per_seed[m], reference.record.per_seed[m]
            out[m] = Comparison(stats.paired_difference(x, y),
                                stats.probability_of_improvement(x, y))
    return out


def instability(cell: Cell, reference: Cell | None) -> dict[str, float]:
    """sigma / sigma_WS of our f_perf and f_gen against warm-start SAC's on the same seeds."""
    if reference is None or cell.record.status.failed or reference.record.status.failed:
        return {}
    out = {}
    for m in SCORES:
        s, ref = np.std(cell.record.per_seed[m]), np.std(reference.record.per_seed[m])
        out[f"instability_{m[2:]}"] = float(s / ref) if ref > 0 else math.inf
    return out


def direction(cell: Cell, reference: Cell | None, name: str = "SAC") -> tuple[str, str]:
    """The paper's direction for the row and our verdict on it, or ``("", "")``.

    The paper's direction: is the row above or below the reference (warm-start SAC, called
    ``name`` in the text) on the score it was selected for (``f_perf_adj``, ``f_gen_adj``)
    in the paper's table. The verdict reads only
    the seed-paired interval of the matching per-seed score (``f_perf``, ``f_gen``; the
    adjusted score has no per-seed value), turned so that positive is the paper's side:
    *holds* (it excludes 0 on the paper's side), *reversed* (on the other), else
    *unresolved at n = N*.
    """
    m = cell.row.selected_for
    if m is None or reference is None or cell.paper is None or reference.paper is None:
        return "", ""
    mine, theirs = getattr(cell.paper, m), getattr(reference.paper, m)
    if mine is None or theirs is None:
        return "", ""
    paper_up = mine > theirs
    claim = (f"{'above' if paper_up else 'below'} {name} on {m} ({mine:.3f} vs {theirs:.3f}); "
             f"tested on paired Δ{m.removesuffix('_adj')}")
    comp = compare(cell, reference).get(m.removesuffix("_adj"))
    if comp is None:
        return claim, "—"
    return claim, stats.verdict(comp.diff if paper_up else comp.diff.negated())


def measured_with(record: EvalResult) -> str:
    """``numerics@commit`` of a record's stamp (``unknown`` before stamps)."""
    stamp = record.extra.get("stamp")
    commit = stamp.get("commit") if isinstance(stamp, dict) else None
    return numerics_of(record.extra) + (f"@{commit}" if commit else "")


def _fmt(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"


def table_rows(table: Sequence[Cell]) -> list[dict[str, str]]:
    """One dict per row: ours beside the paper's for every score, the comparison with
    warm-start SAC on the same seeds and the verdict on the paper's direction (see
    :func:`table_notes` for what each column means)."""
    ref = next((c for c in table if c.row.key == REFERENCE), None)
    out = []
    for c in table:
        line = {"row": c.row.key, "paper row": c.paper.algorithm if c.paper else "—",
                "status": f"failed ({c.record.status.value})" if c.record.status.failed
                else "ok", "n": str(len(c.record.seeds))}
        for m in SCORES:
            st = c.ours.get(m)
            for name, ours in ((m, stats.format_interval(st.mean) if st else "—"),
                               (f"{m}_adj", _fmt(st.adjusted) if st else "—")):
                p = getattr(c.paper, name) if c.paper else None
                line[f"{name} paper"], line[f"{name} ours"] = _fmt(p), ours
                if name == m:
                    line[f"{m} std"] = _fmt(st.std) if st else "—"
            line[f"{m} IQM"] = _fmt(st.iqm) if st else "—"
        inst = instability(c, ref)
        for m in ("instability_perf", "instability_gen"):
            p = getattr(c.paper, m) if c.paper else None
            line[f"{m} ours"] = _fmt(inst.get(m))
            line[f"{m} paper"] = _fmt(p)
        comp = compare(c, ref)
        for m in SCORES:
            line[f"Δ{m} vs SAC (paired)"] = stats.format_interval(comp[m].diff, signed=True) \
                if m in comp else "—"
            line[f"P({m} > SAC)"] = _fmt(comp[m].p_improvement) if m in comp else "—"
        line["paper's direction"], line["verdict"] = direction(c, ref)
        line["numerics"] = measured_with(c.record)
        out.append(line)
    return out


def table_notes(seeds: Sequence[int], kappa: float) -> list[str]:
    """The legend of :func:`table_rows`' columns for a table over ``seeds``."""
    n = len(seeds)
    t = f"t_{n - 1} = {stats.t_quantile(n - 1):.2f}" if n > 1 else "no interval at n = 1"
    return [f"n = {n} seeds {list(seeds)} per row; ours: mean [95 % Student t-interval over "
            f"seeds, {t}]; std: population std over seeds (ddof = {stats.STD_DDOF}, the "
            f"fitness's); *_adj ours: mean - kappa * std with kappa = {kappa:g}, a point value "
            f"at n = {n}; IQM: rliable's interquartile mean over seeds",
            "paired: every row is trained on the same seeds as warm-start SAC (row sac), i.e. "
            "the same env seeds (initial states, evaluation episodes); rows of the same engine "
            "(the lockstep trainer) also share the network-initialization and training "
            "streams, a row of another engine (SB3's SAC or PPO) shares the env seeds only; "
            "Δ vs SAC is the mean of the per-seed differences (row - SAC) [95 % t-interval]; "
            "P(> SAC): rliable's probability of improvement (all pairs of seeds, ties 1/2)",
            "numerics: the numerics fingerprint and commit each row was trained with "
            "(metapg_gp.train.numerics; 'unknown' for records written before stamps); rows of "
            "different numerics are never paired (their Δ is '—')",
            "verdict: from the paired interval only (never the point estimates): holds when it "
            "excludes 0 on the side of the paper's direction, reversed when it excludes 0 on "
            "the other side, else unresolved at n = N"]


def figures(table: Sequence[Cell], out: Path, env: str) -> list[Path]:
    """The paper's figures from the cells: perturbation curves, training curves and, where
    logged, entropy and actor gradient norm (best generalizer against SAC)."""
    from metapg_gp.envs import get_env
    from metapg_gp.reports.plots import (
        plot_diagnostics,
        plot_perturbations,
        plot_training_curves,
        title_of,
    )

    ok = [c for c in table if not c.record.status.failed]
    if not ok:
        return []
    rec = ok[0].record
    title = title_of(env, rec.seeds, rec.budget, rec.protocol)
    names = {c.row.key: f"{c.row.loss if c.row.algorithm == 'graph' else c.row.algorithm}"
                        f" ({c.row.key})" for c in ok}
    spec = get_env(env)
    paths = [plot_perturbations({names[c.row.key]: c.record.extra.get("per_config") or {}
                                 for c in ok}, out / f"{env}-perturbation.png", title=title,
                                train_config=spec.train_config, n_seeds=len(rec.seeds),
                                env=env),
             plot_training_curves({names[c.row.key]: c.record.extra.get("curves") or []
                                   for c in ok}, out / f"{env}-training.png", title=title)]
    logs = {names[c.row.key]: c.record.extra["diagnostics"] for c in ok
            if c.row.key in ("sac", "gen")
            and (c.record.extra.get("diagnostics") or {}).get("updates")}
    if logs:
        paths.append(plot_diagnostics(logs, out / f"{env}-entropy-gradnorm.png", title=title))
    return paths


def summary_json(table: Sequence[Cell]) -> str:
    """The cells' settings and per-seed scores as JSON (for the notebook)."""
    return json.dumps([{"row": c.row.key, "loss": c.row.loss, "algorithm": c.row.algorithm,
                        "hyperparams": dict(c.row.hyperparams), "status": c.record.status.value,
                        "env": c.record.env, "seeds": c.record.seeds,
                        "budget": c.record.budget, "protocol": c.record.protocol,
                        "kappa": c.record.kappa, "per_seed": c.record.per_seed,
                        "scores": c.record.scores, "wall_time_s": c.record.wall_time,
                        "cpu_s": c.record.extra.get("cpu_s"),
                        "per_config": c.record.extra.get("per_config"),
                        "error": c.record.error} for c in table], indent=1)


def protocol_lines(env: str, study: Sequence[ProtocolCell], kappa: float) -> list[dict[str, str]]:
    """One line per protocol of a protocol study: warm-start SAC's scores (as
    :func:`table_rows`: mean [t-interval], std, adjusted point value), their distance to the
    paper's warm-start row, and the do-nothing policy's scores."""
    paper = paper_row(env, "Warm-start SAC")
    assert paper.f_perf is not None and paper.f_gen is not None
    out = []
    for cell in study:
        rec = cell.outcome.record
        line = {"protocol": cell.protocol, "status": "ok", "n": str(len(rec.seeds))}
        if rec.status.failed:
            line["status"] = f"failed ({rec.status.value}: {(rec.error or '').splitlines()[0]})"
        else:
            for m in SCORES:
                st = row_stats(rec.per_seed[m], kappa)
                line[m], line[f"{m} std"] = stats.format_interval(st.mean), _fmt(st.std)
                line[f"{m}_adj"] = _fmt(st.adjusted)
            dist = math.hypot(rec.scores["f_perf"] - paper.f_perf,
                              rec.scores["f_gen"] - paper.f_gen)
            line["distance to paper"] = f"{dist:.3f}"
            line["CPU-s"] = f"{rec.extra.get('cpu_s', math.nan):.0f}"
        line["do-nothing f_perf"] = f"{cell.do_nothing['f_perf']:.3f}"
        line["do-nothing f_gen"] = f"{cell.do_nothing['f_gen']:.3f}"
        out.append(line)
    dists = [float(ln["distance to paper"]) for ln in out if "distance to paper" in ln]
    for ln in out:
        if dists and ln.get("distance to paper") == f"{min(dists):.3f}":
            ln["closest"] = "yes"
    return out


def _row_of(env: str, key: str, hyperparams: dict[str, Any]) -> Row:
    """The row named ``key`` of ``env``'s reproduction (a tuned row from its hyperparameters)."""
    known = {r.key: r for r in default_rows(env) + baseline_rows(list(BASELINE_ROWS))}
    if key in known:
        return known[key]
    for suffix in ("hpt-perf", "hpt-gen"):
        if key == suffix or key.endswith(f"-{suffix}"):
            loss = "sb3-sac" if key == suffix else key.removesuffix(f"-{suffix}")
            rows = default_rows(env, {loss: {suffix: hyperparams}})
            return next(r for r in rows if r.key == key)
    raise ConfigError(f"row {key!r} of the cells is not a row of {env}")


def load_cells(path: str | Path) -> tuple[str, list[Row], list[EvalResult]]:
    """A cells file (:func:`summary_json`) read back: its env, rows and records, nothing
    trained. Curves and diagnostics are not in the file (tables only, no figures).

    Raises:
        ConfigError: The file is missing, holds no cells, cells of several envs or a row
            unknown to its env.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"no cells file {p}")
    entries = json.loads(p.read_text())
    envs = {e["env"] for e in entries} if isinstance(entries, list) else set()
    if len(envs) != 1:
        raise ConfigError(f"{p} should hold the cells of one env, found {sorted(envs)}")
    env = envs.pop()
    rows, records = [], []
    for e in entries:
        extra = {k: e[k] for k in ("cpu_s", "per_config") if e.get(k) is not None}
        rows.append(_row_of(env, e["row"], e["hyperparams"]))
        records.append(EvalResult(fingerprint=None, status=Status(e["status"]),
                                  scores=e["scores"], per_seed=e["per_seed"], seeds=e["seeds"],
                                  env=env, budget=e["budget"],
                                  wall_time=e.get("wall_time_s") or 0.0, error=e["error"],
                                  extra=extra, kappa=e["kappa"],
                                  protocol=e["protocol"]))
    return env, rows, records
