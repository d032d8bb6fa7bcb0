"""Figures in the paper's style (matplotlib's Agg canvas; no global backend change).

- :func:`plot_perturbations`: normalized return against each perturbation value, mean ± std
  over seeds, one panel per parameter (paper Fig. "perturbation" of Sec. 4.2 and App. D);
- :func:`plot_training_curves`: training episode return, mean ± std over seeds;
- :func:`plot_diagnostics`: policy entropy and actor gradient norm over training (Sec. 4.3);
- :func:`plot_population` / :func:`plot_run`: a run's candidates, front and warm start.

Every curve is drawn (lines of equal data are merged into one labelled line instead of one
hiding another), bands are named, axes say what and in which unit, and titles give the env,
the seeds, the budget and the protocol.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from metapg_gp.errors import MetaPGError
from metapg_gp.scoring.records import EvalResult, Status, finite_scores

PARAM_LABELS = {("pendulum", "mass"): "pendulum mass (kg)",
                ("pendulum", "length"): "pendulum length (m)",
                ("cartpole", "pole_length"): "pole length (m)",
                ("walker", "thigh_length"): "thigh half-length (m)",
                ("", "mass"): "mass coefficient (× default)",
                ("", "friction"): "friction coefficient (× default)",
                ("", "torque"): "torque multiplier (× default)"}


def param_label(param: str, env: str = "") -> str:
    """Axis label of a perturbation parameter, with its unit (env-specific where needed)."""
    return PARAM_LABELS.get((env, param)) or PARAM_LABELS.get(("", param)) or \
        param.replace("_", " ")


def new_figure(ncols: int, nrows: int = 1, width: float = 4.6, height: float = 3.6) -> Any:
    """A matplotlib figure of ``ncols`` x ``nrows`` panels of ``width`` x ``height`` inches,
    drawn off screen (no pyplot state, no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * ncols, height * nrows))
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Any, path: str | Path, layout: bool = True) -> Path:
    """Write ``fig`` to ``path`` (folders made, tight layout unless ``layout`` is False: the
    caller laid it out, 120 dpi); returns the path.

    Raises:
        MetaPGError: one line when the file cannot be written.
    """
    out = Path(path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if layout:
            fig.tight_layout()
        fig.savefig(out, dpi=120)
    except OSError as exc:
        raise MetaPGError(f"cannot write {out}: {exc.strerror}") from None
    return out


def merge_same(curves: Mapping[str, Any]) -> dict[str, Any]:
    """Curves keyed by label with identical data merged under one joined label
    (``"best performer = best generalizer"``), so no line hides another."""
    out: dict[str, Any] = {}
    for label, data in curves.items():
        same = next((k for k, v in out.items() if v == data), None)
        if same is None:
            out[label] = data
        else:
            out[f"{same} = {label}"] = out.pop(same)
    return out


def title_of(env: str, seeds: Sequence[int] | int, budget: str, protocol: str = "") -> str:
    """``"pendulum · 10 seeds · budget paper · protocol train200-eval2000"``."""
    n = seeds if isinstance(seeds, int) else len(seeds)
    parts = [env, f"{n} seed{'s' if n != 1 else ''}", f"budget {budget}"]
    if protocol:
        parts.append(f"protocol {protocol}")
    return " · ".join(parts)


def plot_perturbations(per_config: Mapping[str, Mapping[str, Any]], path: str | Path, *,
                       title: str = "", train_config: Mapping[str, float] | None = None,
                       n_seeds: int | None = None, env: str = "") -> Path:
    """Normalized return against each perturbation value, mean ± std over seeds.

    One panel per single parameter; a combined grid (several parameters at once, the Brax
    table's PP4) has no one axis and is left out (its mean is in the f_gen score).

    Args:
        per_config: Label -> an evaluation record's ``extra["per_config"]`` (per parameter:
            ``values``, ``mean`` and ``std`` over seeds).
        path: Output PNG.
        title: Figure title (see :func:`title_of`).
        train_config: Training values, drawn as dotted lines.
        n_seeds: Seeds behind each mean (named in the band's label).
        env: The env (for axis labels with units).

    Raises:
        MetaPGError: when no curve has per-config returns.
    """
    usable = merge_same({k: v for k, v in per_config.items() if v})
    if not usable:
        raise MetaPGError("no per-config returns to plot (failed or surrogate evaluations)")
    first = next(iter(usable.values()))
    params = [p for p, c in first.items()
              if not any(isinstance(v, (list, tuple)) for v in c["values"])]
    fig = new_figure(len(params))
    band = f"±1 std over {n_seeds} seeds" if n_seeds else "±1 std over seeds"
    for k, param in enumerate(params):
        ax = fig.add_subplot(1, len(params), k + 1)
        for i, (label, data) in enumerate(usable.items()):
            c = data.get(param)
            if not c:
                continue
            x, m, s = np.asarray(c["values"]), np.asarray(c["mean"]), np.asarray(c["std"])
            color = f"C{i}"
            ax.plot(x, m, marker="o", ms=3, lw=1.4, color=color, label=label)
            ax.fill_between(x, m - s, m + s, color=color, alpha=0.15,
                            label=band if i == 0 else None)
        values = next(d[param]["values"] for d in usable.values() if d.get(param))
        if min(values) > 0 and max(values) / min(values) > 20:
            ax.set_xscale("log")
        if train_config and param in train_config:
            ax.axvline(train_config[param], color="0.5", ls=":", lw=1, label="training value")
        ax.set_xlabel(param_label(param, env))
        ax.set_ylabel("normalized return")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def _mean_std(rows: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    n = min(len(r) for r in rows)
    a = np.asarray([r[:n] for r in rows], dtype=np.float64)
    return a.mean(axis=0), a.std(axis=0)


def plot_training_curves(curves: Mapping[str, Sequence[Sequence[float]]], path: str | Path, *,
                         title: str = "", ylabel: str = "training episode return") -> Path:
    """Training curves: episode return per episode, mean ± std over seeds.

    Args:
        curves: Label -> per seed, the return of every training episode (a record's
            ``extra["curves"]``).
        path: Output PNG.
        title: Figure title.
        ylabel: What the returns are (with units).

    Raises:
        MetaPGError: when there is no curve with episodes.
    """
    usable = merge_same({k: v for k, v in curves.items() if v and min(map(len, v)) > 0})
    if not usable:
        raise MetaPGError("no training curves to plot")
    fig = new_figure(1, width=6.0)
    ax = fig.add_subplot(1, 1, 1)
    for i, (label, rows) in enumerate(usable.items()):
        m, s = _mean_std(rows)
        x = np.arange(1, len(m) + 1)
        ax.plot(x, m, color=f"C{i}", lw=1.4, label=f"{label} ({len(rows)} seeds)")
        ax.fill_between(x, m - s, m + s, color=f"C{i}", alpha=0.15)
    ax.set_xlabel("training episode")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, title="band: ±1 std over seeds", title_fontsize=7)
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def plot_diagnostics(logs: Mapping[str, Mapping[str, Any]], path: str | Path, *,
                     title: str = "") -> Path:
    """Policy entropy and actor gradient norm over training, mean ± std over seeds (the
    paper's Cartpole analysis figure, Sec. 4.3).

    Args:
        logs: Label -> a record's ``extra["diagnostics"]``: ``updates`` (update index of each
            log point), ``entropy`` and ``actor_grad_norm`` (per seed, one value per point).
        path: Output PNG.
        title: Figure title.

    Raises:
        MetaPGError: when there is nothing logged.
    """
    usable = {k: v for k, v in logs.items() if v and v.get("updates")}
    if not usable:
        raise MetaPGError("no entropy / gradient-norm logs to plot")
    fig = new_figure(2)
    for j, (key, label) in enumerate((("entropy", "policy entropy (nats)"),
                                      ("actor_grad_norm", "actor gradient L2 norm"))):
        ax = fig.add_subplot(1, 2, j + 1)
        for i, (name, log) in enumerate(usable.items()):
            m, s = _mean_std(log[key])
            x = np.asarray(log["updates"][:len(m)])
            ax.plot(x, m, color=f"C{i}", lw=1.4, label=f"{name} ({len(log[key])} seeds)")
            ax.fill_between(x, m - s, m + s, color=f"C{i}", alpha=0.15)
        ax.set_xlabel("gradient update")
        ax.set_ylabel(label)
        if key == "actor_grad_norm":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, title="band: ±1 std over seeds", title_fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


# ---------------------------------------------------------------------------- run plots
def plot_population(view: Any, path: Path) -> Path:
    """Every candidate of a run on its meta-training scores: trained ones (ringed when the
    cache answered duplicates of it), hurdle rejections along the bottom at their hurdle
    return, the final population, the front and the warm start; a second panel with the
    meta-validation scores when validated.

    Args:
        view: A :class:`~metapg_gp.search.results.RunView`.
        path: Output PNG.
    """
    names = view.names[:2] if len(view.names) > 1 else (view.names[0], view.names[0])
    panels = [("meta-train", lambda m: m.train)]
    if view.validation:
        panels.append(("meta-validation", lambda m: m.validation))
    train = list(view.store.evaluations("train"))
    scored = [ev for ev in train if finite_scores(ev.record, names)]
    hurdle = [ev for ev in train if ev.record.status is Status.HURDLE_FAILED]
    reached = _times_reached(view)
    final = [ind.record for ind in view.evo.final_population
             if finite_scores(ind.record, names)]
    fig = new_figure(len(panels), width=5.6, height=4.4)
    for k, (label, pick) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        if k == 0:
            xs = [ev.record.scores[names[0]] for ev in scored]
            ys = [ev.record.scores[names[1]] for ev in scored]
            ax.scatter(xs, ys, s=10, c="0.65", label=f"trained candidates ({len(scored)})")
            dup = [ev for ev in scored if reached.get(ev.key, 1) > 1]
            if dup:
                hits = sum(reached[e.key] - 1 for e in dup)
                ax.scatter([ev.record.scores[names[0]] for ev in dup],
                           [ev.record.scores[names[1]] for ev in dup], s=60, facecolors="none",
                           edgecolors="tab:orange", lw=0.8,
                           label=f"also reached by duplicates ({hits} cache hits)")
            if hurdle:
                hx = [float(ev.record.extra.get("hurdle_f_perf", 0.0)) for ev in hurdle]
                ax.scatter(hx, [-0.03] * len(hx), marker="x", s=14, c="tab:red", lw=0.8,
                           label=f"hurdle rejected ({len(hurdle)}; x = hurdle return)")
            ax.scatter([r.scores[names[0]] for r in final], [r.scores[names[1]] for r in final],
                       s=16, c="tab:blue", label=f"final population ({len(final)})")
        else:
            vals = [m.validation for m in view.validated
                    if m.validation is not None and finite_scores(m.validation, names)]
            ax.scatter([r.scores[names[0]] for r in vals], [r.scores[names[1]] for r in vals],
                       s=16, c="tab:blue", label=f"validated ({len(vals)})")
        recs = [pick(m) for m in view.members]
        front = sorted((r.scores[names[0]], r.scores[names[1]]) for r in recs
                       if r is not None and finite_scores(r, names))
        if front:
            ax.plot(*zip(*front), "o-", c="tab:red", ms=5, lw=1,
                    label=f"Pareto front ({len(front)})")
        ref = None if view.reference is None else pick(view.reference)
        if ref is not None and finite_scores(ref, names):
            ax.scatter([ref.scores[names[0]]], [ref.scores[names[1]]], marker="*", s=160,
                       c="k", label=f"{view.config.warm_start} (warm start)", zorder=5)
        ax.set(xlabel=f"{names[0]} (normalized, mean − κ·std)",
               ylabel=f"{names[1]} (normalized, mean − κ·std)")
        c = view.config
        seeds = c.train_seeds if k == 0 else view.validation["seeds"]
        ax.set_title(f"{label}: {title_of(c.env, seeds, c.budget, c.protocol or '')}",
                     fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper left")  # fronts lie top right, rejections below
    return save_figure(fig, path)


def _times_reached(view: Any) -> dict[str, int]:
    """Evaluation key -> how many candidates of the run had it (1 = no duplicate)."""
    counts: dict[str, int] = {}
    log = view.store.logbook()
    for g in range(len(log)):
        roles = ("population", "offspring") if g == 0 else ("offspring",)
        for role in roles:
            for m in view.store.members(g, role):
                counts[m.key] = counts.get(m.key, 0) + 1
    return counts


def plot_perturbation(view: Any, path: Path) -> Path | str:
    """Per-config returns of the best performer, best generalizer and SAC (Sec. 4.2 figures)
    of a run; a message instead when the records carry no ``extra["per_config"]``."""
    from metapg_gp.envs import get_env

    chosen = [("best performer", view.best("best-performer")),
              ("best generalizer", view.best("best-generalizer")),
              (f"{view.config.warm_start} (warm start)", view.reference)]
    curves: dict[str, Any] = {}
    seeds: Sequence[int] = ()
    for label, m in chosen:
        if m is None:
            continue
        rec: EvalResult | None = view.scored(m)
        per = rec.extra.get("per_config") if rec is not None else None
        if not per:
            return ("skipping the perturbation plot: no per-config returns in the records "
                    "(evaluate() stores them in extra['per_config'])")
        curves[label] = per
        seeds = rec.seeds if rec is not None else seeds
    if not curves:
        return "skipping the perturbation plot: no member with finite scores"
    c = view.config
    try:
        train = get_env(c.env).train_config
    except MetaPGError:
        train = None
    return plot_perturbations(curves, path, train_config=train, n_seeds=len(seeds), env=c.env,
                              title=title_of(c.env, seeds, c.budget, c.protocol or ""))


def hypervolume_curve(logbook: Sequence[Mapping[str, Any]]) -> dict[str, list[float]]:
    """Hypervolume of the front after each logbook row, with the evaluations and CPU-hours
    spent by then (rows without a hypervolume, from older runs, are skipped)."""
    evals, cpu, hv = [], [], []
    total_evals, total_cpu = 0.0, 0.0
    for row in logbook:
        total_evals += float(row.get("evals") or 0)
        total_cpu += float(row.get("cpu_s") or 0)
        if isinstance(row.get("hypervolume"), (int, float)):
            evals.append(total_evals)
            cpu.append(total_cpu / 3600)
            hv.append(float(row["hypervolume"]))
    return {"evaluations": evals, "cpu_hours": cpu, "hypervolume": hv}


def plot_hypervolume(curves: Mapping[str, Sequence[Mapping[str, Any]]], path: str | Path, *,
                     title: str = "", reference: str = "(0, 0)") -> Path:
    """The front's hypervolume against trained evaluations and against CPU-hours, one line
    per run (a run's logbook rows).

    Args:
        curves: Label -> logbook rows.
        path: Output PNG.
        title: Figure title.
        reference: The reference point, for the axis label.

    Raises:
        MetaPGError: when no run logged a hypervolume.
    """
    data = {k: hypervolume_curve(v) for k, v in curves.items()}
    data = {k: v for k, v in data.items() if v["hypervolume"]}
    if not data:
        raise MetaPGError("no hypervolume in the logbook (older runs lack it)")
    fig = new_figure(2, height=3.6 + 0.2 * len(data))
    for j, (key, label) in enumerate((("evaluations", "trained evaluations"),
                                      ("cpu_hours", "CPU-hours"))):
        ax = fig.add_subplot(1, 2, j + 1)
        for i, (name, d) in enumerate(data.items()):
            ax.step(d[key], d["hypervolume"], where="post", color=f"C{i}", lw=1.4, label=name)
        ax.set_xlabel(label)
        ax.set_ylabel(f"front hypervolume (reference {reference})")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.05 * len(data), 1, 1))  # one legend under both panels
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", fontsize=7, frameon=False)
    return save_figure(fig, path, layout=False)


def _arm(run_dir: Path, config: Any) -> str:
    """A run's label on a comparison plot: its folder (with its parent: run folders are often
    all named ``run``) and the search choices that differ between arms of one experiment."""
    return (f"{run_dir.parent.name}/{run_dir.name}: {config.schedule}, {config.selection} "
            f"selection, {config.mutation} mutation, seed {config.seed}")


def plot_run(run_dir: str | Path, compare: Sequence[str | Path] = ()) -> list[str]:
    """Write ``population.png``, ``perturbation.png`` and ``hypervolume.png``; one message
    line per output.

    Args:
        run_dir: The run.
        compare: Other runs (arms of the same experiment, e.g. another selection rule) whose
            hypervolume curves are drawn beside this run's on its ``hypervolume.png``.
    """
    from metapg_gp.search.results import RunView
    from metapg_gp.search.store import RunStore

    with RunStore.open(run_dir, readonly=True) as store:
        view = RunView(store)
        out = [f"wrote {plot_population(view, store.run_dir / 'population.png')}"]
        pert = plot_perturbation(view, store.run_dir / "perturbation.png")
        out.append(f"wrote {pert}" if isinstance(pert, Path) else pert)
        c = view.config
        curves = {_arm(store.run_dir, c) if compare else f"{c.schedule}, seed {c.seed}":
                  store.logbook()}
        for other in compare:
            with RunStore.open(other, readonly=True) as arm:
                curves[_arm(arm.run_dir, RunView(arm).config)] = arm.logbook()
        try:
            hv = plot_hypervolume(curves, store.run_dir / "hypervolume.png",
                                  title=title_of(c.env, c.train_seeds, c.budget, c.protocol or ""))
            out.append(f"wrote {hv}")
        except MetaPGError as exc:
            out.append(f"skipping the hypervolume plot: {exc}")
        return out
