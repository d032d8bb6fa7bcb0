"""Score arithmetic on hand-computed examples (Eq. 1-3, App. C)."""

from __future__ import annotations

import numpy as np
import pytest

from metapg_gp.scoring import fitness


def test_perf_is_mean_over_episodes() -> None:
    assert fitness.f_perf(np.array([[0.2, 0.4], [1.0, 0.0]])).tolist() == pytest.approx([0.3, 0.5])


def test_gen_averages_per_parameter_then_across() -> None:
    # mass sweep: 2 values x 2 episodes, mean 0.25; length sweep: 3 values x 2 episodes,
    # mean 0.5. Pooling all 10 episodes would give 0.4; the paper's rule gives 0.375.
    mass = np.array([[0.0, 0.5], [0.5, 0.0]])
    length = np.array([[0.5, 0.5], [1.0, 0.0], [0.5, 0.5]])
    assert fitness.f_gen({"mass": mass, "length": length}) == pytest.approx(0.375)
    assert fitness.f_gen({"pole_length": length}) == pytest.approx(0.5)


def test_gen_keeps_a_seed_axis() -> None:
    seeds = np.stack([np.full((3, 2), 0.2), np.full((3, 2), 0.6)])
    assert fitness.f_gen({"x": seeds}).tolist() == pytest.approx([0.2, 0.6])


def test_stability_adjusted_and_instability() -> None:
    # seeds 0.8, 0.6: mean 0.7, population std 0.1
    assert fitness.stability_adjusted([0.8, 0.6]) == pytest.approx(0.6)
    assert fitness.stability_adjusted([0.8, 0.6], kappa=2.0) == pytest.approx(0.5)
    assert fitness.stability_adjusted([0.5]) == pytest.approx(0.5)
    assert fitness.instability([0.8, 0.6], reference_std=0.05) == pytest.approx(2.0)


def test_summarize_names_every_score() -> None:
    s = fitness.summarize([0.8, 0.6], [0.4, 0.4], kappa=1.0, reference_std=(0.1, 0.2))
    assert s == pytest.approx({"f_perf": 0.7, "f_gen": 0.4, "f_perf_std": 0.1, "f_gen_std": 0.0,
                               "f_perf_adj": 0.6, "f_gen_adj": 0.4, "instability_perf": 1.0,
                               "instability_gen": 0.0})


@pytest.mark.parametrize("kappa", [0.0, 0.5, 2.0])
def test_summarize_applies_kappa_to_both_adjusted_scores(kappa: float) -> None:
    perf, gen = [0.2, 0.4, 0.9], [0.1, 0.3, 0.2]
    out = fitness.summarize(perf, gen, kappa=kappa)
    assert out["f_perf_adj"] == pytest.approx(0.5 - kappa * np.std(perf))
    assert out["f_gen_adj"] == pytest.approx(0.2 - kappa * np.std(gen))
    assert out["f_perf_std"] == pytest.approx(np.std(perf))  # ddof 0, the paper's
