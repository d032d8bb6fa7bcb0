"""The symbolic-regression language (``primitives/symbolic.py``) and the GP benchmark
(``benchmarks/gp``, ``metapg bench gp``)."""

from __future__ import annotations

import ast
import csv
import itertools
import json
import re
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
import sympy
import torch
from deap import gp
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.genome.graph import LossGraph, Node
from metapg_gp.genome.trees import intern_tree
from metapg_gp.language.kinds import SCALAR, ShapeError, Tensor, concrete
from metapg_gp.language.primitive_set import PrimitiveError, TypedPrimitiveSet
from metapg_gp.language.registry import get_language
from primitives import symbolic
from primitives.symbolic import (
    OPS,
    RegressionContext,
    build_symbolic_set,
    register_symbolic,
    regression_errors,
)

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture(scope="module")
def bench() -> dict[str, ModuleType]:
    """The benchmark's modules (the ``benchmarks.gp`` package)."""
    from benchmarks.gp import dag_search, evaluations, methods, problems, tree_search

    register_symbolic()
    return {"dag": dag_search, "evals": evaluations, "problems": problems, "tree": tree_search,
            "gp_defaults": methods.Defaults()}


# ----------------------------------------------------------------------------- the language
def test_language_is_declared_only_through_the_public_api() -> None:
    tree = ast.parse((ROOT / "primitives" / "symbolic.py").read_text())
    imported = {(node.module, a.name) for node in ast.walk(tree)
                if isinstance(node, ast.ImportFrom) and node.module
                for a in node.names}
    ours = {(m, n) for m, n in imported if m.startswith(("metapg_gp", "primitives"))}
    assert {m for m, _ in ours} <= {"metapg_gp.language.kinds",
                                    "metapg_gp.language.primitive_set",
                                    "metapg_gp.language.registry"}, ours
    assert not [n for _, n in ours if n.startswith("_")], ours
    register_symbolic()
    pset = get_language("symbolic")
    assert isinstance(pset, TypedPrimitiveSet)
    assert pset.input_names == ("x", "one") and pset.output_names == ("y",)
    assert tuple(pset.ops) == OPS
    assert pset.inputs["x"].shape == ("B", "1") and pset.inputs["one"].shape == SCALAR


@pytest.mark.parametrize("name", OPS)
def test_symbolic_op_shape_rule_and_sympy_agree_with_torch(name: str) -> None:
    pset = build_symbolic_set()
    spec = pset.ops[name]
    rng = np.random.default_rng(0)
    for shapes in itertools.product(*(pset.arg_shape(k) for k in spec.in_kinds)):
        try:
            out_shape = spec.shape(*shapes)
        except ShapeError:
            continue
        # away from the protected regions (|y| > eps for div, |x| > eps for log, x < 20 for exp)
        sizes = [concrete(s) for s in shapes if s is not None]
        args = [torch.as_tensor(rng.uniform(0.2, 1.5, n) * rng.choice([-1.0, 1.0], n))
                for n in sizes]
        out = spec.fn(*args)
        assert tuple(out.shape) == concrete(out_shape)
        symbols = sympy.symbols(f"a0:{spec.arity}")
        reference = sympy.lambdify(symbols, spec.sympy(*symbols), "numpy")
        want = np.broadcast_to(reference(*(a.numpy() for a in args)), out.shape)
        np.testing.assert_allclose(out.numpy(), want, rtol=1e-12)


def test_protected_forms_are_finite_where_the_plain_ones_are_not() -> None:
    pset = build_symbolic_set()
    zero, big = torch.zeros(3, 1, dtype=torch.float64), torch.full((3, 1), 1e3)
    assert torch.equal(pset.ops["div"].fn(torch.ones(3, 1), zero), torch.ones(3, 1))
    assert torch.equal(pset.ops["log"].fn(zero), zero)
    assert torch.isfinite(pset.ops["exp"].fn(big)).all()
    errors = regression_errors(torch.full((1, 1), float("inf")), torch.zeros(4, 1))
    assert errors.rmse == errors.max_abs == float("inf") and not errors.hit(0.01)


def test_a_broken_primitive_fails_when_declared() -> None:
    pset = build_symbolic_set()
    with pytest.raises(PrimitiveError, match="shape rule says"):
        pset.add_op("total", [Tensor], Tensor, lambda x: x.sum(), shape=lambda s: s,
                    sympy=lambda x: x)
    with pytest.raises(PrimitiveError, match="no SymPy mapping"):
        pset.add_op("cube", [Tensor], Tensor, lambda x: x**3, shape=lambda s: s, sympy=None)


def test_a_graph_evaluates_through_the_generic_compiled_graph() -> None:
    from metapg_gp.genome.compile import CompiledGraph

    register_symbolic()
    nodes = [Node("x"), Node("one"), Node("mul", (0, 0)), Node("add", (2, 1)), Node("y", (3,))]
    graph = LossGraph(nodes, max_size=8, language="symbolic")
    ctx = RegressionContext.from_points([-1.0, 0.5, 2.0])
    y = CompiledGraph(graph).output("y", ctx)
    assert torch.allclose(y, ctx.x**2 + 1)
    assert regression_errors(y, ctx.x**2 + 1).hit(1e-12)


# ----------------------------------------------------------------------------- the benchmark
def _sympy_of(text: str) -> sympy.Basic:
    """An expression printed as ``add(mul(x, x), one)`` through the language's own SymPy
    mappings (a walk over the parsed call tree, no string eval)."""
    pset = get_language("symbolic")

    def walk(node: ast.expr) -> Any:
        if isinstance(node, ast.Name):
            return pset.inputs[node.id].symbol
        assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        return pset.ops[node.func.id].sympy(*(walk(a) for a in node.args))

    return walk(ast.parse(text, mode="eval").body)


def test_problems_follow_the_standard_sampling(bench: dict[str, ModuleType]) -> None:
    problems = bench["problems"]
    for name, lo, hi in (("nguyen-1", -1, 1), ("nguyen-7", 0, 2), ("nguyen-8", 0, 4)):
        p = problems.make_problem(name)
        xs = p.context.x.flatten()
        assert len(xs) == 20 and lo <= float(xs.min()) and float(xs.max()) <= hi
    p = problems.make_problem("nguyen-1")
    assert torch.allclose(p.target, p.context.x**3 + p.context.x**2 + p.context.x)
    assert torch.equal(p.context.x, problems.make_problem("nguyen-1").context.x)
    with pytest.raises(ValueError, match="unknown function"):
        problems.make_problem("nguyen-99")


def test_a_dag_and_a_tree_of_one_expression_share_a_cache_key(
        bench: dict[str, ModuleType]) -> None:
    evals = bench["evals"].Evaluations(bench["problems"].make_problem("nguyen-1"), 10, 0.01, 100)
    nodes = [Node("x"), Node("one"), Node("sin", (1,)), Node("mul", (0, 0)),
             Node("add", (3, 0)), Node("y", (4,))]
    graph = LossGraph(nodes, max_size=8, language="symbolic")
    tree = gp.PrimitiveTree.from_string("add(mul(x, x), x)", bench["tree"].tree_primitive_set())
    other = gp.PrimitiveTree.from_string("add(x, mul(x, x))", bench["tree"].tree_primitive_set())
    key = bench["dag"].expression_key(graph, evals)
    assert key == intern_tree(evals.table, tree)
    assert key != intern_tree(evals.table, other)


def test_the_dag_search_finds_nguyen_1_within_a_small_budget(
        bench: dict[str, ModuleType]) -> None:
    """x^3 + x^2 + x, found by LossGraphs in the symbolic language with the App. B mutation and
    NSGA-II (one individual per expression; seed 2 succeeds, like half of the seeds)."""
    problem = bench["problems"].make_problem("nguyen-1")
    outcomes = []
    for _ in range(2):
        evals = bench["evals"].Evaluations(problem, 2000, 0.01, 10 * 2000)
        bench["dag"].run_dag(evals, bench["dag"].DagSettings(dedup=True), seed=2)
        outcomes.append((evals.success_at, evals.candidates, evals.best_expr))
        assert evals.success_at is not None and evals.success_at <= 2000
        assert evals.best.max_abs < 0.01
    assert outcomes[0] == outcomes[1]  # deterministic by seed
    x = sympy.Symbol("x")
    assert sympy.expand(_sympy_of(outcomes[0][2]) - (x**3 + x**2 + x)) == 0


def test_the_tree_gp_finds_nguyen_1_within_a_small_budget(
        bench: dict[str, ModuleType]) -> None:
    problem = bench["problems"].make_problem("nguyen-1")
    evals = bench["evals"].Evaluations(problem, 2000, 0.01, 10 * 2000)
    bench["tree"].run_tree(evals, bench["tree"].TreeSettings(), seed=2)
    assert evals.success_at is not None and evals.best.max_abs < 0.01


def test_bench_gp_runs_end_to_end_and_prints_every_figure(tmp_path: Path) -> None:
    out = runner.invoke(app, ["bench", "gp", "--runs", "2", "--budget", "200",
                              "--functions", "nguyen-1,unwrapped_ball", "--out", str(tmp_path)])
    assert out.exit_code == 0, out.output
    text = out.output
    for function in ("nguyen-1", "unwrapped_ball"):
        for method in ("dag", "dag-dedup", "tree"):
            row = (rf"{function}\s+{method}\s+\d/2 \(\d+%\)\s+\S+ \[\S+, \S+\]\s+(\d+|-)\s+"
                   rf"\d+\s+\d+%\s+\d+\s+\d+")
            assert re.search(row, text), (function, method)
    assert re.search(r"successes over all functions: dag \d+/4, dag-dedup \d+/4, tree \d+/4",
                     text)
    assert re.search(r"wall \d+ s, CPU \d+ s", text)
    assert "re-run: python benchmarks/bench_gp.py --part benchmark --runs 2 --budget 200" in text
    with (tmp_path / "runs.csv").open() as f:
        runs = list(csv.DictReader(f))
    assert len(runs) == 12 and {r["method"] for r in runs} == {"dag", "dag-dedup", "tree"}
    assert all(int(r["evaluations"]) <= 200 for r in runs)
    assert len((tmp_path / "summary.csv").read_text().splitlines()) == 1 + 6
    table = (tmp_path / "table.md").read_text()
    assert table.count("\n") == 2 + 6 + 1 + 2 + 3 + 2  # two tables, then the re-run line
    assert table.splitlines()[-1].startswith(
        "Re-run: `python benchmarks/bench_gp.py --part benchmark --runs 2 --budget 200")
    assert re.search(r"dag-dedup\s+\d+/4\s+\S+\s+\d/2\s+[\d.]+\s+\d/\d/\d", text)  # Fisher p
    assert {r["end"] for r in runs} <= {"success", "budget", "cap"}
    merged = runner.invoke(app, ["bench", "gp", "--merge", str(tmp_path / "runs.csv")])
    assert merged.exit_code == 0, merged.output
    line = re.search(r"successes over all functions: .*", text)
    assert line and line.group(0) in merged.output  # the same runs, the same report
    assert f"re-run: python benchmarks/bench_gp.py --merge {tmp_path / 'runs.csv'}\n" in \
        merged.output  # a merge's command is the merge alone
    assert (tmp_path / "success_and_error.png").read_bytes()[:4] == b"\x89PNG"


def test_a_killed_benchmark_resumes_from_its_finished_runs(tmp_path: Path) -> None:
    """Each run is kept under OUT/cells/ as it ends; a re-run reuses the finished runs (a row
    cut short by the kill is dropped and run again) and gives the uninterrupted result."""
    command = ["bench", "gp", "--runs", "2", "--budget", "150", "--functions", "nguyen-1",
               "--methods", "dag-es,tree"]
    whole = runner.invoke(app, [*command, "--out", str(tmp_path / "whole")])
    assert whole.exit_code == 0, whole.output
    killed = tmp_path / "killed" / "cells"
    killed.mkdir(parents=True)
    for path in (tmp_path / "whole" / "cells").iterdir():
        if not path.name.startswith("nguyen-1__dag-es"):  # that cell never started
            (killed / path.name).write_bytes(path.read_bytes())
    (tree,) = killed.glob("nguyen-1__tree__*.csv")
    lines = tree.read_text().splitlines(keepends=True)
    assert len(lines) == 3  # header and two runs
    tree.write_text(lines[0] + lines[1] + lines[2][:25])  # killed while writing run 2
    partial = runner.invoke(app, ["bench", "gp", "--merge", str(killed)])  # its finished runs
    assert partial.exit_code == 0, partial.output
    assert re.search(r"successes over all functions: tree \d/1\n", partial.output)
    resumed = runner.invoke(app, [*command, "--out", str(tmp_path / "killed")])
    assert resumed.exit_code == 0, resumed.output
    assert re.search(r"nguyen-1\s+tree .*\(1 runs from .*nguyen-1__tree__\w+\.csv\)",
                     resumed.output)
    assert not re.search(r"nguyen-1\s+dag-es .*runs from", resumed.output)

    def outcomes(out: str) -> list[dict[str, str]]:
        with (tmp_path / out / "runs.csv").open() as f:
            return [{k: v for k, v in r.items() if k not in ("wall_s", "cpu_s")}
                    for r in csv.DictReader(f)]

    assert outcomes("killed") == outcomes("whole") and len(outcomes("whole")) == 4
    assert len(tree.read_text().splitlines()) == 3  # the cut row is gone
    again = runner.invoke(app, [*command, "--out", str(tmp_path / "killed")])
    assert again.exit_code == 0 and again.output.count("(2 runs from") == 2, again.output
    other = runner.invoke(app, [*command[:5], "120", *command[6:], "--out",
                                str(tmp_path / "killed")])  # another budget: other cells
    assert other.exit_code == 0 and "runs from" not in other.output, other.output
    assert len(list(killed.glob("nguyen-1__tree__*.csv"))) == 2
    config = json.loads(tree.with_suffix(".json").read_text())
    assert (config["budget"], config["method"], config["settings_type"]) == (
        150, "tree", "TreeSettings")


def test_importing_the_language_registers_nothing() -> None:
    from metapg_gp.language import registry

    source = (ROOT / "primitives" / "symbolic.py").read_text()
    calls = [n for n in ast.parse(source).body
             if isinstance(n, ast.Expr) and isinstance(n.value, ast.Call)]
    assert not calls  # no module-level call: importing has no side effect
    assert symbolic.TARGET == "primitives.symbolic:build_symbolic_set"
    register_symbolic()
    assert registry.LANGUAGES["symbolic"] == symbolic.TARGET


# ----------------------------------------------------------------------------- the fair rules
def test_every_method_meets_the_same_candidate_cap(bench: dict[str, ModuleType]) -> None:
    """The tree's unchanged copies are candidates like a DAG's repeated expressions, so the
    cap ends a tree run too; ``end`` says which rule ended each run."""
    problem = bench["problems"].make_problem("nguyen-4")
    evals = bench["evals"].Evaluations(problem, 10_000, 0.0, 600)
    bench["tree"].run_tree(evals, bench["tree"].TreeSettings(population=100), seed=0)
    assert evals.candidates == 600 and evals.evaluations < 600 and evals.end == "cap"
    dag = bench["evals"].Evaluations(problem, 10_000, 0.0, 600)
    bench["dag"].run_dag(dag, bench["dag"].DagSettings(population=20, loop="es"), seed=0)
    assert dag.candidates == 600 and dag.end == "cap"
    small = bench["evals"].Evaluations(problem, 50, 0.0, 10**6)
    bench["tree"].run_tree(small, bench["tree"].TreeSettings(population=100), seed=0)
    assert (small.evaluations, small.end) == (50, "budget")


def test_settings_functions_are_never_reported(bench: dict[str, ModuleType]) -> None:
    problems = bench["problems"]
    assert set(problems.SETTINGS_NAMES) == {"koza-2", "koza-3", "keijzer-1"}
    assert not set(problems.SETTINGS_NAMES) & set(problems.NAMES)
    koza2 = problems.make_problem("koza-2")
    x = koza2.context.x
    assert len(x) == 20 and torch.allclose(koza2.target, x**5 - 2 * x**3 + x)
    assert len(problems.make_problem("keijzer-1").context.x) == 21
    out = runner.invoke(app, ["bench", "gp", "--part", "settings", "--functions", "nguyen-1"])
    assert out.exit_code != 0 and "not a settings function" in str(out.exception)


def test_constants_for_both_methods(bench: dict[str, ModuleType]) -> None:
    problem = bench["problems"].make_problem("unwrapped_ball")
    tree = bench["tree"]
    pset = tree.tree_primitive_set(constants=True)
    assert tree.ERC_NAME in pset.mapping
    evals = bench["evals"].Evaluations(problem, 150, 0.01, 3000)
    tree.run_tree(evals, tree.TreeSettings(population=50, constants=True), seed=1)
    assert evals.evaluations == 150 and evals.best.rmse < 1e9
    from benchmarks.gp.methods import RunResult, method_settings, run_constant, run_one

    settings = method_settings("dag-es", bench["gp_defaults"], {}, constants=True)
    assert settings.constants and -1 <= run_constant(3) <= 1
    result = run_one(problem, "dag-es", 3, settings, budget=100, hit=0.01, max_candidates=2000)
    assert isinstance(result, RunResult) and result.evaluations == 100
    graph = LossGraph([Node("x"), Node("one"), Node("c"), Node("add", (0, 2)), Node("y", (3,))],
                      max_size=8, language="symbolic_c")
    from metapg_gp.genome.compile import CompiledGraph

    ctx = problem.context.with_constant(0.25)
    assert torch.allclose(CompiledGraph(graph).output("y", ctx), ctx.x + 0.25)


def test_settings_are_chosen_written_and_read_back(tmp_path: Path) -> None:
    command = ["bench", "gp", "--part", "settings", "--runs", "1", "--budget", "40",
               "--functions", "koza-2", "--methods", "dag-es,tree", "--grid-sizes", "12",
               "--grid-lambdas", "2", "4", "--grid-tree-populations", "30", "--out",
               str(tmp_path)]
    out = runner.invoke(app, command)
    assert out.exit_code == 0, out.output
    data = json.loads((tmp_path / "settings.json").read_text())
    assert data["chosen"]["tree"] == {"population": 30}
    assert data["chosen"]["dag-es"]["max_size"] == 12
    assert data["provenance"]["functions"] == ["koza-2"] and len(data["provenance"]["grid"]) == 3
    assert "re-run: python benchmarks/bench_gp.py --part settings" in out.output
    cells = sorted((tmp_path / "cells").glob("*.csv"))
    assert len(cells) == 3  # one per grid point: a stopped search resumes at the run
    again = runner.invoke(app, command)  # every run reused: the same choice
    assert again.exit_code == 0 and sorted((tmp_path / "cells").glob("*.csv")) == cells
    assert all(len(c.read_text().splitlines()) == 2 for c in cells)  # header, the one run
    assert json.loads((tmp_path / "settings.json").read_text())["chosen"] == data["chosen"]
    run = runner.invoke(app, ["bench", "gp", "--runs", "1", "--budget", "30", "--functions",
                              "nguyen-1", "--methods", "dag-es,tree", "--settings",
                              str(tmp_path / "settings.json")])
    assert run.exit_code == 0, run.output
    assert "tree: TreeSettings(population=30" in run.output
    assert f"(from {tmp_path / 'settings.json'})" in run.output


def test_the_plot_of_a_partial_merge_leaves_missing_cells_out(tmp_path: Path) -> None:
    """A running benchmark's cells folder lacks the cells not started yet; its report is
    plotted with what exists (it raised KeyError)."""
    from benchmarks.gp import report
    from benchmarks.gp.methods import RunResult

    def run(function: str, method: str, seed: int) -> RunResult:
        return RunResult(function, method, seed, seed == 0, 10 if seed == 0 else None, 0.1,
                         0.2, 100, 150, 1.0, 1.0, 5, "x", "success" if seed == 0 else "budget")

    summaries = [report.summarize([run(f, m, s) for s in range(n)])
                 for f, m, n in (("nguyen-1", "tree", 3), ("nguyen-1", "dag-cx", 3),
                                 ("nguyen-2", "tree", 2))]  # nguyen-2 dag-cx not started
    report.plot(summaries, tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
