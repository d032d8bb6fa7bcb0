"""Figures of a `metapg reproduce scores --env ant|humanoid` run from its `ENV-cells.json`.

`metapg reproduce scores` writes the tables and cells first, then its figures; its
perturbation plot (`metapg_gp.reports.plots.plot_perturbations`) draws one x value per grid
point and stops at the combined grid (PP4), whose points are (mass, friction, torque) triples.
This script draws the same figures from the cells: the three single-parameter sweeps with
`plot_perturbations`, the training curves with `plot_training_curves`, and the combined grid
as the mean normalized return over the grid points that share each value of one coefficient
(a marginal of PP4, mean over seeds).

Usage: python docs/results/ant-quick/make_figures.py OUT ENV [RUN_DIR]
(e.g. docs/results/ant-quick ant; RUN_DIR defaults to runs/reproduce-ENV).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from metapg_gp.envs import get_env  # noqa: E402
from metapg_gp.reports import plots  # noqa: E402
from metapg_gp.reports.plots import plot_perturbations, plot_training_curves, title_of  # noqa: E402

# plots.PARAM_LABELS names "mass" after Pendulum's; here it is a coefficient
LABELS = {"mass": "mass coefficient", "friction": "friction coefficient",
          "torque": "torque multiplier"}


def main(out: Path, env: str, run_dir: Path) -> None:
    cells = [c for c in json.loads((out / f"{env}-cells.json").read_text())
             if c["status"] == "ok"]
    spec = get_env(env)
    plots.PARAM_LABELS = {**plots.PARAM_LABELS, **LABELS}
    rec = cells[0]
    title = title_of(env, rec["seeds"], rec["budget"], rec["protocol"])
    names = {c["row"]: f"{c['loss']} ({c['row']})" for c in cells}
    singles = {names[c["row"]]: {p: v for p, v in c["per_config"].items() if p != "combined"}
               for c in cells}
    plot_perturbations(singles, out / f"{env}-perturbation.png", title=title,
                       train_config=spec.train_config, n_seeds=len(rec["seeds"]))
    # training curves: episode returns per seed, from the run store's records
    from metapg_gp.genome.fingerprint import fingerprint
    from metapg_gp.search.store import RunStore
    from metapg_gp.zoo import get_loss

    store = RunStore.open(run_dir, readonly=True)
    curves = {s.record.fingerprint: s.record.extra.get("curves") or []
              for s in store.evaluations("reproduce") if s.record.env == env}
    store.close()
    by_row = {names[c["row"]]: curves.get(fingerprint(get_loss(c["loss"])).digest, [])
              for c in cells}
    if by_row:
        plot_training_curves(by_row, out / f"{env}-training.png", title=title)
    params = spec.combined["combined"]
    fig, axes = plt.subplots(1, len(params), figsize=(4.4 * len(params), 3.8), squeeze=False)
    for k, p in enumerate(params):
        ax = axes[0, k]
        for i, c in enumerate(cells):
            pc = c["per_config"]["combined"]
            vals = np.asarray(pc["values"])[:, k]
            mean = np.asarray(pc["mean"])
            xs = sorted(set(vals.tolist()))
            ax.plot(xs, [mean[vals == x].mean() for x in xs], marker="o", ms=3,
                    color=f"C{i}", label=names[c["row"]])
        ax.axvline(spec.train_config[p], color="0.5", ls=":", lw=1, label="training value")
        ax.set_xlabel(f"{LABELS[p]} (the others swept jointly)")
        ax.set_ylabel("normalized return, mean over PP4 points")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title} — combined grid (PP4), marginal means", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / f"{env}-combined.png", dpi=120)


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3]) if len(sys.argv) > 3 else
         Path("runs") / f"reproduce-{sys.argv[2]}")
