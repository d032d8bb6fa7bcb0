"""The discovery run's promotions: the population's distinct losses (fingerprints) per
checkpoint, the front's hypervolume at each doubling of CPU-hours (the logbook's), the
hurdle's scores (rung 0), each candidate that reached
rung 2, its S_train score on rung 1 (3 seeds) beside its rung-2 score (10 seeds, the same
budget), its seed-paired difference from warm-start SAC on rung 2 (per-seed f_perf and f_gen,
the same 10 seeds; t-interval and verdict of ``metapg_gp.scoring.stats``), and its formula's
diff against SAC. After ``metapg validate``: each validated loss's per-seed f_perf on S_valid
with its count of poor seeds (below 0.8), and, for losses whose validation scores are equal,
the largest difference between their fingerprint gradients (a fingerprint that split one loss).

Run (read-only on the store; safe while the run goes on):
    python docs/results/discovery-pendulum/promotions.py docs/results/discovery-pendulum/run
"""

from __future__ import annotations

import itertools
import sys
from typing import Any

from metapg_gp.formulas import diff, format_diff
from metapg_gp.genome.fingerprint import fingerprint, gradients
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.budgets import get_budget
from metapg_gp.scoring.stats import paired_difference, verdict
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.ladder import RUNG_LABEL
from metapg_gp.search.store import RunStore
from metapg_gp.status import Status
from metapg_gp.zoo import sac


def hurdle_lines(scores: list[float], threshold: float) -> list[str]:
    """The hurdle's normalized returns, below and at or above its threshold (range, median)."""
    out = []
    for name, part in (("below", [x for x in scores if x < threshold]),
                       ("at or above", [x for x in scores if x >= threshold])):
        part.sort()
        span = (f"in [{part[0]:.3f}, {part[-1]:.3f}], median {part[len(part) // 2]:.3f}"
                if part else "")
        out.append(f"  {name} {threshold}: {len(part)} {span}")
    return out


def main(run_dir: str) -> None:
    scores: dict[str, dict[int, dict[str, float]]] = {}  # fingerprint -> rung -> scores
    per_seed: dict[str, dict[str, list[float]]] = {}  # fingerprint -> rung 2's per-seed scores
    graphs: dict[str, str] = {}
    hurdle: list[float] = []
    with RunStore.open(run_dir, readonly=True) as store:
        for stored in store.evaluations("train"):
            rec, rung = stored.record, stored.record.extra.get(RUNG_LABEL)
            if isinstance(rec.extra.get("hurdle_f_perf"), float):
                hurdle.append(rec.extra["hurdle_f_perf"])
            if rec.status is Status.OK and rec.fingerprint and rung in (1, 2):
                scores.setdefault(rec.fingerprint, {})[rung] = rec.scores
                if rung == 2:
                    per_seed[rec.fingerprint] = rec.per_seed
                graphs[rec.fingerprint] = stored.graph_json
        last = store.last_generation()
        kinds = [{key_fingerprint(m.key) for m in store.members(g, "population")}
                 for g in range(0 if last is None else last + 1)]
        book = store.logbook()
    print(doubling_line(book))
    warm = fingerprint(sac()).digest
    only_sac = sum(k == {warm} for k in kinds)
    print(f"population: distinct fingerprints per checkpoint {[len(k) for k in kinds]}; "
          f"warm-start SAC alone in {only_sac} of {len(kinds)} checkpoints\n")
    threshold = get_budget("paper").hurdle.threshold  # type: ignore[union-attr]
    print(f"hurdle (rung 0: the paper hurdle's normalized return; a random policy scores "
          f"~0.40): {len(hurdle)} candidates")
    print("\n".join(hurdle_lines(hurdle, threshold)) + "\n")
    top = [fp for fp, by in scores.items() if 2 in by and 1 in by]
    print(f"rung 1 (3 seeds): {len(scores)} candidates; promoted to rung 2 (10 seeds): "
          f"{len(top)}")
    print("fingerprint  f_perf_adj 3 -> 10 seeds   f_gen_adj 3 -> 10 seeds")
    for fp in top:
        a, b = scores[fp][1], scores[fp][2]
        print(f"{fp[:10]}   {a['f_perf_adj']:.3f} -> {b['f_perf_adj']:.3f}            "
              f"{a['f_gen_adj']:.3f} -> {b['f_gen_adj']:.3f}"
              + ("   warm start" if fp == warm else ""))
    print("\nrung 2, seed-paired against SAC (10 seeds; mean [95% t-interval], verdict):")
    print("fingerprint  delta f_perf                       delta f_gen")
    halves = []
    for fp in top:
        if fp == warm or warm not in per_seed:
            continue
        cells = []
        for key in ("f_perf", "f_gen"):
            d = paired_difference(per_seed[fp][key], per_seed[warm][key])
            halves.append((key, (d.high - d.low) / 2))
            cells.append(f"{d.value:+.3f} [{d.low:+.3f}, {d.high:+.3f}] {verdict(d):<18}")
        print(f"{fp[:10]}   " + " ".join(cells))
    for key in ("f_perf", "f_gen"):
        h = sorted(x for k, x in halves if k == key)
        if h:
            print(f"median half-width of the {key} interval: {h[len(h) // 2]:.3f} (a loss must "
                  f"beat SAC by about this much on 10 seeds for the difference to hold)")
    for fp in top:
        if fp != warm:
            graph = LossGraph.from_json(graphs[fp])
            print(f"\n{fp[:10]} against SAC:\n" + format_diff(diff(graph)))
    validation_lines(run_dir)


def doubling_line(book: list[dict[str, Any]]) -> str:
    """The front's hypervolume at the last checkpoint within 1/2, 1, 2, 4, 8... CPU-hours."""
    spent, points = 0.0, []
    for row in book:
        spent += float(row["cpu_s"])
        points.append((spent / 3600.0, float(row["hypervolume"])))
    if not points:
        return "hypervolume: no checkpoint yet"
    marks, hours = [], 0.5
    while hours < points[-1][0]:
        within = [hv for h, hv in points if h <= hours]
        if within:
            marks.append(f"{hours:g} h {within[-1]:.4f}")
        hours *= 2
    marks.append(f"end ({points[-1][0]:.2f} h) {points[-1][1]:.4f}")
    return "front hypervolume by CPU-hours of training: " + ", ".join(marks) + "\n"


POOR = 0.8  # a poorly trained seed: SAC's f_perf is 0.91-0.93 on a good one


def validation_lines(run_dir: str) -> None:
    """Per-seed f_perf of every validated loss, and fingerprints that split one loss."""
    with RunStore.open(run_dir, readonly=True) as store:
        stored = list(store.evaluations("validate"))
    if not stored:
        return
    print(f"\nmeta-validation, per-seed f_perf (seeds {stored[0].record.seeds}; poor: below "
          f"{POOR}):")
    same: dict[tuple[float, ...], list[tuple[str, str]]] = {}
    for e in stored:
        f = e.record.per_seed.get("f_perf", [])
        print(f"{e.record.fingerprint[:10]}   " + " ".join(f"{x:.3f}" for x in f)
              + f"   poor {sum(x < POOR for x in f)}")
        same.setdefault(tuple(f), []).append((e.record.fingerprint or "", e.graph_json))
    for group in (g for g in same.values() if len(g) > 1):
        grads = {fp: gradients(LossGraph.from_json(j)) for fp, j in group}
        for a, b in itertools.combinations(grads, 2):
            gap = max(float(abs(grads[a][i] - grads[b][i]).max()) for i in (0, 1))
            print(f"equal per-seed scores, {a[:10]} and {b[:10]}: their fingerprint "
                  f"gradients differ by at most {gap:.2g}")

if __name__ == "__main__":
    main(sys.argv[1])
