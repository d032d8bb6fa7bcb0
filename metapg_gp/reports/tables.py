"""Tables a user reads. The run as a terminal table (PySR's equations table): one row per front
member with its scores in each phase, the change against the SAC warm start, the instability
against SAC and the simplified formulas; a header line with the run's counts and rates. And
the tables of ``metapg reproduce`` and ``metapg tune`` (lines of named columns) as Markdown
and CSV files."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from metapg_gp.formulas import readable_many
from metapg_gp.scoring import stats
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.ladder import RUNG_LABEL as RUNG
from metapg_gp.search.results import RunView
from metapg_gp.search.store import RunStore
from metapg_gp.train.numerics import numerics_of


def _fmt(x: Any) -> str:
    return f"{x:.3f}" if isinstance(x, float) and math.isfinite(x) else "-"


def show_run(run_dir: str | Path) -> str:
    """The run as a table: scores, instability vs SAC, simplified formulas (PySR style)."""
    with RunStore.open(run_dir, readonly=True) as store:
        return table(RunView(store))


def summary(view: RunView) -> str:
    """The header line: generation, evaluations, cache hits, hurdle rejections, CPU time and
    the rates derived from them (from the run's logbook), and the population's size and
    distinct losses (fingerprints) at the last checkpoint."""
    c = view.config
    log = view.store.logbook()
    hits = sum(_num(r, "cache_hits") for r in log)
    hurdle = sum(_num(r, "hurdle") for r in log)
    evals = sum(_num(r, "evals") for r in log)
    cpu_s = sum(_num(r, "cpu_s") for r in log)
    rates = (f"  ({evals / cpu_s * 3600:.0f} evaluations per CPU-hour, cache hit rate "
             f"{hits / max(hits + evals, 1):.0%}, hurdle rejection rate "
             f"{hurdle / max(evals, 1):.0%})") if cpu_s > 0 else ""
    hv = next((r["hypervolume"] for r in reversed(log)
               if isinstance(r.get("hypervolume"), (int, float))), None)
    hv_text = "" if hv is None else f"  hypervolume {hv:.4f} (reference 0 per objective)"
    pop = view.evo.population
    distinct = len({key_fingerprint(ind.key) for ind in pop})
    return (f"run {view.store.run_dir}  env {c.env}  preset {c.preset or '-'}  schedule "
            f"{c.schedule}  generation {view.evo.generation}  evaluations "
            f"{view.evo.evaluations}  cache hits {hits:.0f}  hurdle rejections {hurdle:.0f}  "
            f"CPU {cpu_s:.0f} s" + rates + hv_text
            + f"  population {len(pop)} ({distinct} distinct "
            f"{'loss' if distinct == 1 else 'losses'})")


def rung_summary(log: Sequence[Mapping[str, Any]]) -> str:
    """The per-rung line of a run with a fidelity ladder: evaluations and CPU-seconds at each
    rung over the logbook (rung 0: stopped by the hurdle), then the top rung's evaluations per
    CPU-hour of the whole ladder (what a top-rung score costs, every lower rung's work
    included: the figure to set against a single-fidelity run plus its validation); empty
    without a ladder."""
    evals: list[float] = []
    cpu: list[float] = []
    for row in log:
        for total, key in ((evals, "rung_evals"), (cpu, "rung_cpu_s")):
            values = row.get(key)
            if not isinstance(values, list):
                continue
            total.extend([0.0] * (len(values) - len(total)))
            for k, v in enumerate(values):
                total[k] += float(v) if isinstance(v, (int, float)) else 0.0
    if not evals:
        return ""
    cpu += [0.0] * (len(evals) - len(cpu))
    parts = [f"rung {k}{' (hurdle)' if k == 0 else ''}: {n:.0f} evaluations, {c:.1f} CPU-s"
             for k, (n, c) in enumerate(zip(evals, cpu))]
    hours = sum(cpu) / 3600
    if hours > 0:
        parts.append(f"top rung {len(evals) - 1}: {evals[-1] / hours:.1f} evaluations per "
                     f"CPU-hour of the ladder")
    return "fidelity ladder  " + "; ".join(parts)


def _num(row: dict[str, Any], key: str) -> float:
    v = row.get(key, 0)
    return float(v) if isinstance(v, (int, float)) else 0.0


def table(view: RunView) -> str:
    """The front as a table with formulas (see the module docstring)."""
    c, names = view.config, view.names
    rungs = rung_summary(view.store.logbook())
    lines = [summary(view), *([rungs + f" (ladder {c.fidelity})"] if rungs else []),
             f"objectives {', '.join(f'{n} ({w:+g})' for n, w in c.objectives)}  "
             f"S_train {list(c.train_seeds)}" +
             (f"  S_valid {view.validation['seeds']}" if view.validation else "  not validated")]
    ref = view.reference
    phases: list[tuple[str, Any]] = [("train", lambda m: m.train)]
    if view.validation is not None:
        phases.append(("valid", lambda m: m.validation))
    inst = [k for k in ("instability_perf", "instability_gen")
            if any(k in (m.validation or m.train).scores for m in view.members)]
    head = ["#", "fingerprint", *[f"{p} {n}" for p, _ in phases for n in names],
            *[f"{k.replace('instability', 'instab')} (σ/σ_SAC)" for k in inst], "role"]
    rows = []
    for m in ([ref] if ref is not None else []) + view.members:
        row = ["SAC" if m is ref else str(m.index), m.fingerprint[:10]]
        for _, pick in phases:  # scores, and the change against SAC in the same phase
            rec, ref_rec = pick(m), pick(ref) if ref is not None else None
            for n in names:
                if rec is not None and rec.status.failed:
                    row.append(f"failed ({rec.status.value})")
                    continue
                v = rec.scores.get(n) if rec is not None else None
                r = ref_rec.scores.get(n) if ref_rec is not None else None
                same_rung = rec is None or ref_rec is None or \
                    rec.extra.get(RUNG) == ref_rec.extra.get(RUNG)  # fidelity ladder
                delta = (f" ({v - r:+.3f})" if m is not ref and isinstance(v, float) and
                         isinstance(r, float) and math.isfinite(v - r) and same_rung else "")
                row.append(_fmt(v) + delta)
        row += [_fmt((m.validation or m.train).scores.get(k)) for k in inst]
        rung = m.train.extra.get(RUNG)
        zoo = None if m is ref else view.zoo_match(m)
        row.append(", ".join((["warm start"] if m is ref else view.roles(m))
                             + ([f"= zoo {zoo}"] if zoo is not None else [])
                             + ([f"rung {rung}"] if rung is not None else [])))
        rows.append(row)
    aligned = _aligned([head, *rows])
    lines.append(aligned[0])
    shown = ([ref] if ref is not None else []) + view.members
    for line, forms in zip(aligned[1:], readable_many([m.graph for m in shown])):
        lines.append(line)
        for f in forms.values():
            lines.append(f"      {f}")
    if not view.members:
        lines.append("(empty front: no graph with finite scores yet)")
    lines += paired(view)
    return "\n".join(lines)


def _paired_cells(rec: EvalResult | None, ref: EvalResult, names: Sequence[str]) -> list[str]:
    """Per objective: the seed-paired difference of its per-seed score (``f_perf`` for
    ``f_perf_adj``: an adjusted score has no per-seed value) from ``ref``, with its
    t-interval and verdict."""
    cells = []
    for n in names:
        m = n.removesuffix("_adj")
        if rec is None or rec.status.failed:
            cells.append("failed" if rec is not None else "-")
        elif numerics_of(rec.extra) != numerics_of(ref.extra):
            cells.append("not paired (numerics differ)")
        elif m in rec.per_seed and m in ref.per_seed and rec.seeds == ref.seeds:
            d = stats.paired_difference(rec.per_seed[m], ref.per_seed[m])
            cells.append(f"{stats.format_interval(d, signed=True)} {stats.verdict(d)}")
        else:
            cells.append("-")
    return cells


def paired(view: RunView) -> list[str]:
    """The held-out phases seed-paired against warm-start SAC on the same seeds: every
    meta-validated candidate (not only the validated front) and every meta-test, each
    objective's per-seed score as mean difference [95 % t-interval] and verdict (*holds*:
    above SAC, *reversed*: below, else *unresolved at n = N*;
    :func:`~metapg_gp.scoring.stats.verdict`). Empty before ``metapg validate``."""
    ref = view.reference
    if ref is None:
        return []
    blocks: list[tuple[str, list[tuple[str, EvalResult | None]], EvalResult | None]] = []
    if view.validation is not None:
        blocks.append((f"meta-validation, S_valid {view.validation['seeds']}",
                       [(m.fingerprint, m.validation) for m in view.validated], ref.validation))
    for t in view.tests:
        blocks.append((f"meta-test on {t['env']}, seeds {t['seeds']} ({t['member']})",
                       [(key_fingerprint(t["key"]),
                         view.phase_record(key_fingerprint(t["key"]), "test", t["env"],
                                           t["seeds"]))],
                       view.phase_record(ref.fingerprint, "test", t["env"], t["seeds"])))
    out = []
    for title, rows, ref_rec in blocks:
        if ref_rec is None or ref_rec.status.failed:
            continue
        head = ["fingerprint", *[f"Δ{n.removesuffix('_adj')} vs SAC" for n in view.names]]
        body = [[fp[:10], *_paired_cells(rec, ref_rec, view.names)] for fp, rec in rows]
        out += ["", f"{title}: seed-paired against warm-start SAC (mean [95 % t-interval], "
                    "verdict)", *_aligned([head, *body])]
    return out


def _aligned(rows: Sequence[Sequence[str]]) -> list[str]:
    """Rows of cells as lines, each column padded to its widest cell."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(x.ljust(w) for x, w in zip(r, widths)) for r in rows]


def _columns(lines: Sequence[Mapping[str, str]]) -> list[str]:
    """Every key of the lines, in the order first met."""
    return list(dict.fromkeys(k for ln in lines for k in ln))


def markdown(lines: Sequence[Mapping[str, str]], title: str, notes: Sequence[str] = ()) -> str:
    """Table lines as Markdown under a ``###`` title, the notes as a list below."""
    cols = _columns(lines)
    head = "| " + " | ".join(cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(ln.get(c, "") for c in cols) + " |" for ln in lines]
    return "\n".join([f"### {title}", "", head, sep, *body, "", *[f"- {n}" for n in notes]])


def write_table(lines: Sequence[Mapping[str, str]], out: Path, stem: str, title: str,
                notes: Sequence[str] = ()) -> list[Path]:
    """``stem.csv`` and ``stem.md`` (:func:`markdown`) in ``out`` (created if needed)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_columns(lines))
        w.writeheader()
        w.writerows(lines)
    (out / f"{stem}.md").write_text(markdown(lines, title, notes) + "\n")
    return [out / f"{stem}.csv", out / f"{stem}.md"]
