"""Reproducing the paper's tables and figures with this code: the reproduction's records
(cells, :mod:`metapg_gp.search.cells`) as tables beside the paper's numbers.

A row of a table compares our mean over seeds, with a 95 % percentile-bootstrap interval, to
the paper's value, and says whether the paper's direction holds: an evolved loss above
warm-start SAC on the score it was selected for.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metapg_gp.errors import ConfigError
from metapg_gp.reports.paper import Reported, paper_row
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.cache import Outcome
from metapg_gp.search.cells import ProtocolCell, Row

METRICS = ("f_perf", "f_perf_adj", "f_gen", "f_gen_adj")
BOOTSTRAP_SAMPLES = 10_000


@dataclass
class Cell:
    """A row's evaluation record and the statistics of a table line."""

    row: Row
    record: EvalResult
    paper: Reported | None
    ours: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """metric -> (value, 95 % interval low, high)."""


def bootstrap(per_seed: Sequence[float], *, kappa: float | None = None,
              samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> tuple[float, float, float]:
    """The mean (or ``mean - kappa * std`` with ``kappa``) over seeds and its 95 % percentile
    bootstrap interval (seeds resampled with replacement; a fixed generator, so tables are
    reproducible). Identical seeds give a point."""
    x = np.asarray(per_seed, dtype=np.float64)

    def stat(a: np.ndarray) -> np.ndarray:
        m = a.mean(axis=-1)
        return m if kappa is None else m - kappa * a.std(axis=-1)

    value = float(stat(x))
    rng = np.random.default_rng(seed)
    draws = stat(x[rng.integers(0, len(x), size=(samples, len(x)))])
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return value, float(lo), float(hi)


def _interval(per_seed: Sequence[float], metric: str, kappa: float) -> tuple[float, float, float]:
    """:func:`bootstrap` of a metric (``*_adj``: of the raw per-seed scores, with ``kappa``)."""
    return bootstrap(per_seed, kappa=kappa if metric.endswith("_adj") else None)


def score_cell(row: Row, record: EvalResult, paper: Reported | None, kappa: float) -> Cell:
    """One table cell: ``record``'s statistics (mean or mean - kappa * std, with a bootstrap
    interval, per metric) beside the paper's row ``paper``."""
    cell = Cell(row, record, paper)
    if not record.status.failed:
        for m in METRICS:
            xs = record.per_seed.get(m.removesuffix("_adj"))
            if xs:
                cell.ours[m] = _interval(xs, m, kappa)
    return cell


def cells(rows: Sequence[Row], outcomes: Sequence[Outcome], env: str,
          kappa: float) -> list[Cell]:
    """Table cells: each row's record with its statistics and the paper's row."""
    out = []
    for row, o in zip(rows, outcomes, strict=True):
        try:
            paper = paper_row(env, row.paper)
        except ConfigError:
            paper = None
        out.append(score_cell(row, o.record, paper, kappa))
    return out


def instability(cell: Cell, reference: Cell | None) -> dict[str, float]:
    """sigma / sigma_WS of our f_perf and f_gen against warm-start SAC's on the same seeds."""
    if reference is None or cell.record.status.failed or reference.record.status.failed:
        return {}
    out = {}
    for m in ("f_perf", "f_gen"):
        s, ref = np.std(cell.record.per_seed[m]), np.std(reference.record.per_seed[m])
        out[f"instability_{m[2:]}"] = float(s / ref) if ref > 0 else math.inf
    return out


def direction(cell: Cell, reference: Cell | None) -> str:
    """``"holds"``, ``"does not hold"`` or ``""``: is the row above warm-start SAC on the
    score it was selected for, as in the paper?"""
    m = cell.row.selected_for
    if m is None or reference is None or cell.paper is None or m not in cell.ours \
            or m not in reference.ours:
        return ""
    ref_paper = paper_row(cell.record.env, reference.row.paper)
    paper_up = getattr(cell.paper, m) > getattr(ref_paper, m)
    ours_up = cell.ours[m][0] > reference.ours[m][0]
    word = "above" if paper_up else "below"
    return f"{'holds' if ours_up == paper_up else 'does not hold'} ({word} SAC on {m})"


def _fmt(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"


def _fmt_interval(v: float, lo: float, hi: float) -> str:
    return f"{v:.3f} [{lo:.3f}, {hi:.3f}]"


def table_rows(table: Sequence[Cell]) -> list[dict[str, str]]:
    """One dict per row: ours, the paper's and the difference for every metric."""
    ref = next((c for c in table if c.row.key == "sac"), None)
    out = []
    for c in table:
        line = {"row": c.row.key, "paper row": c.paper.algorithm if c.paper else "—",
                "status": f"failed ({c.record.status.value})" if c.record.status.failed
                else "ok"}
        for m in METRICS:
            p = getattr(c.paper, m) if c.paper else None
            line[f"{m} paper"] = _fmt(p)
            if m in c.ours:
                v = c.ours[m][0]
                line[f"{m} ours"] = _fmt_interval(*c.ours[m])
                line[f"{m} Δ"] = "—" if p is None else f"{v - p:+.3f}"
            else:
                line[f"{m} ours"], line[f"{m} Δ"] = "—", "—"
        inst = instability(c, ref)
        for m in ("instability_perf", "instability_gen"):
            p = getattr(c.paper, m) if c.paper else None
            line[f"{m} ours"] = _fmt(inst.get(m))
            line[f"{m} paper"] = _fmt(p)
        line["paper's direction"] = direction(c, ref)
        out.append(line)
    return out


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
    """One line per protocol of a protocol study: warm-start SAC's scores, their distance to
    the paper's warm-start row, and the do-nothing policy's scores."""
    paper = paper_row(env, "Warm-start SAC")
    assert paper.f_perf is not None and paper.f_gen is not None
    out = []
    for cell in study:
        rec = cell.outcome.record
        line = {"protocol": cell.protocol, "status": "ok"}
        if rec.status.failed:
            line["status"] = f"failed ({rec.status.value}: {(rec.error or '').splitlines()[0]})"
        else:
            for m in METRICS:
                line[m] = _fmt_interval(*_interval(rec.per_seed[m.removesuffix("_adj")], m,
                                                   kappa))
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
