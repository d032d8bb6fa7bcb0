"""Run exports (docs/design.md "Store and resume"): ``pareto.json``, the dataset of
Pareto-optimal losses (graph, formulas, scores of every phase), and ``logbook.csv``, one row
per generation; and the :class:`Exports` callback that keeps them current during a run.

Files of a run directory: ``run.sqlite`` (the run store), ``logbook.csv``, ``pareto.json``
(format ``metapg-pareto/1``), and after ``metapg plot`` ``population.png`` and
``perturbation.png`` (see the README's "Run directories").
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from metapg_gp.errors import MetaPGError
from metapg_gp.formulas import readable_many
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.evolve import Callback, Evolution
from metapg_gp.search.results import MemberView, RunView
from metapg_gp.search.store import RunStore

PARETO_FORMAT = "metapg-pareto/1"


def _scores(record: EvalResult | None) -> dict[str, Any] | None:
    if record is None:
        return None
    return {"status": record.status.value, "scores": record.scores, "per_seed": record.per_seed,
            "seeds": record.seeds, "env": record.env, "budget": record.budget,
            "protocol": record.protocol, "kappa": record.kappa, "error": record.error}


def _instability(member: MemberView, ref: MemberView | None) -> dict[str, Any]:
    rec = member.validation or member.train
    out: dict[str, Any] = {k[len("instability_"):]: v for k, v in rec.scores.items()
                           if k.startswith("instability_")}
    if ref is not None:
        ref_rec = ref.validation or ref.train
        out["vs_sac"] = {k: (v - ref_rec.scores[f"instability_{k}"])
                         for k, v in list(out.items())
                         if isinstance(ref_rec.scores.get(f"instability_{k}"), float)}
    return out


def pareto_data(view: RunView) -> dict[str, Any]:
    """The content of ``pareto.json``: the dataset of Pareto-optimal losses."""
    ref = view.reference
    readable = readable_many([m.graph for m in view.members])
    return {
        "format": PARETO_FORMAT,
        "run": {"env": view.config.env, "preset": view.config.preset,
                "generations": view.evo.generation, "evaluations": view.evo.evaluations,
                "seeds": {"train": list(view.config.train_seeds),
                          "validation": (view.validation or {}).get("seeds")},
                "merged_from": view.store.get_meta("merged_from")},
        "objectives": [list(o) for o in view.config.objectives],
        "reference": None if ref is None else {
            "name": view.config.warm_start, "fingerprint": ref.fingerprint,
            "meta_train": _scores(ref.train), "meta_validation": _scores(ref.validation)},
        "members": [{
            "index": m.index, "fingerprint": m.fingerprint, "roles": view.roles(m),
            "zoo": view.zoo_match(m),
            "graph": m.graph.to_dict(), "formulas": f,
            "meta_train": _scores(m.train), "meta_validation": _scores(m.validation),
            "meta_test": {env: _scores(r) for env, r in m.tests.items()},
            "instability": _instability(m, ref)} for m, f in zip(view.members, readable)],
    }


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def write_logbook_csv(store: RunStore, path: Path | None = None) -> Path:
    """``logbook.csv``: one row per generation (counts, CPU-seconds, best and mean scores).

    Args:
        store: The run store.
        path: Output file (default: in the run directory).
    """
    rows = store.logbook()
    path = path or store.run_dir / "logbook.csv"
    header: list[str] = []
    for row in rows:
        header += [k for k in row if k not in header]
    try:
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=header)
            w.writeheader()
            w.writerows(rows)
    except OSError as exc:
        raise MetaPGError(f"cannot write {path}: {exc.strerror}") from None
    return path


def export_run(run_dir: str | Path) -> list[Path]:
    """Write ``pareto.json`` and ``logbook.csv`` into the run directory."""
    with RunStore.open(run_dir) as store:
        return [write_pareto(RunView(store)), write_logbook_csv(store)]


def write_pareto(view: RunView, path: Path | None = None) -> Path:
    """``pareto.json`` (see :func:`pareto_data`).

    Args:
        view: The run.
        path: Output file (default: in the run directory).
    """
    path = path or view.store.run_dir / "pareto.json"
    text = json.dumps(_json_safe(pareto_data(view)), indent=1) + "\n"
    try:
        path.write_text(text)
    except OSError as exc:
        raise MetaPGError(f"cannot write {path}: {exc.strerror}") from None
    return path




class Exports(Callback):
    """Keeps ``logbook.csv`` current after each generation; writes ``pareto.json`` at the end."""

    def on_generation(self, evo: Evolution, record: dict[str, Any]) -> None:
        if evo.store.path != ":memory:":
            write_logbook_csv(evo.store)

    def on_end(self, evo: Evolution) -> None:
        if evo.store.path != ":memory:":
            write_pareto(RunView(evo.store))
