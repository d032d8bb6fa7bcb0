"""Each zoo entry's simplified formula equals the paper's equation (as SymPy expressions)."""

from __future__ import annotations

import pytest
import sympy
from sympy import Abs, Min, atan, exp, log

from metapg_gp import formulas as fm
from metapg_gp.genome.fingerprint import fingerprint
from metapg_gp.language.symbols import ATilde, LogPi, MinI, Qf, QTargf, a_t, gamma, r_t, s_next, s_t
from metapg_gp.zoo import ZOO, get_loss

at, an = ATilde(s_t), ATilde(s_next)          # ã_t, ã_{t+1}
lp, lpn = LogPi(at, s_t), LogPi(an, s_next)   # log pi(ã_t|s_t), log pi(ã_{t+1}|s_{t+1})
Q = Qf(s_t, a_t)


def _td(value: sympy.Basic) -> sympy.Basic:
    """(r + gamma * value - Q_i(s_t, a_t))^2"""
    return (r_t + gamma * value - Q) ** 2


# Paper equations; log(x) of the search language is the protected log(|x|).
PAPER: dict[str, tuple[sympy.Basic, sympy.Basic]] = {
    "sac": (lp - MinI(Qf(s_t, at)), _td(MinI(QTargf(s_next, an)) - lpn)),            # App. D
    "cartpole_perf": (log(Abs(Min(exp(lpn), gamma))) - MinI(Qf(s_t, at)),           # Sec. 4.3
                      _td(QTargf(s_next, an))),
    "cartpole_gen": (lp - MinI(Qf(s_next, at)),
                     atan(_td(MinI(QTargf(s_next, at)) - lp))),
    "walker_perf": (r_t + gamma * (MinI(QTargf(s_next, an)) - atan(gamma / Q)) - Qf(s_t, at),
                    _td(MinI(QTargf(s_next, an)) - atan(gamma / Q))),               # App. E.1
    "walker_gen": (sympy.Rational(2, 10) * lpn / (Qf(s_next, an) - lpn / 10)
                   - MinI(Qf(s_t, an)), _td(Qf(s_next, an) - lpn / 10)),
    "pendulum_perf": (2 * atan(lp) - MinI(Qf(s_t, at)), _td(QTargf(s_next, at) - lp)),
    "pendulum_gen": (log(Abs(lp)) - MinI(Qf(s_t, at)), _td(QTargf(s_next, at) - log(Abs(lp)))),
    "ant_perf": (lpn - MinI(Q),                                                      # App. E.2
                 Abs(_td(MinI(QTargf(s_t, an)) - gamma)
                     * (r_t + gamma * (MinI(Qf(s_next, an)) - gamma)))),
    "humanoid_perf": (lpn - MinI(Q),
                      (r_t + gamma * (MinI(QTargf(s_t, an)) - lpn) - Q) ** 2
                      * (r_t + gamma * (MinI(QTargf(s_t, an)) - lpn))),
}
# Our readings, not the printed equations: the critic term of the policy loss at ã_t.
PAPER["ant_perf_at"] = (lpn - MinI(Qf(s_t, at)), PAPER["ant_perf"][1])
PAPER["humanoid_perf_at"] = (lpn - MinI(Qf(s_t, at)), PAPER["humanoid_perf"][1])
# ... and the Walker generalizer's critic bootstrapping from the target critic.
PAPER["walker_gen_targ"] = (PAPER["walker_gen"][0], _td(QTargf(s_next, an) - lpn / 10))


def test_paper_equations_cover_the_zoo() -> None:
    assert set(PAPER) == set(ZOO)


def test_zoo_formula_equals_paper(zoo_name: str) -> None:
    graph = ZOO[zoo_name]()
    assert graph.is_consistent and fingerprint(graph).valid
    got = fm.simplified(graph)
    want_pi, want_q = PAPER[zoo_name]
    assert sympy.simplify(got["policy_loss"] - want_pi) == 0
    assert sympy.simplify(got["critic_loss"] - want_q) == 0


def test_text_and_latex_views() -> None:
    text = fm.formulas(get_loss("sac"))
    assert text["policy_loss"] == "L_π = E[log π(ã_{t}|s_t) - min_i Q_i(s_t, ã_{t})]"
    assert "Q_targ_i(s_{t+1}, ã_{t+1})" in text["critic_loss"]
    tex = fm.formulas(get_loss("sac"), latex=True)
    assert r"\log\pi(\tilde{a}_{t}|s_{t})" in tex["policy_loss"]
    assert r"\min_i Q_{targ_i}" in tex["critic_loss"]


def test_diff_against_sac_marks_added_and_removed_terms() -> None:
    d = fm.diff(get_loss("cartpole_perf"))
    # the paper's red: min_i and the entropy term -log pi(a~_{t+1}|s_{t+1}) removed
    assert d["critic_loss"].removed == (-lpn, MinI(fm._HOLE))
    assert lpn not in d["critic_loss"].added
    assert any(t.has(Min) for t in d["policy_loss"].added)  # min(., gamma) added (blue)
    assert fm.diff(get_loss("sac"))["policy_loss"].added == ()


def test_simplify_times_out_to_the_unsimplified_form() -> None:
    x = sympy.Symbol("x")
    hard = sum(sympy.sin(x + k) ** k for k in range(1, 40))
    assert fm.simplify(hard, timeout_s=0.05) == hard


@pytest.mark.slow
def test_walker_performer_learns_pendulum_at_the_quick_budget() -> None:
    """The paper's Walker performer is a DDPG-like loss (``- Q(s_t, ã_t)``, no entropy): it
    learns Pendulum as SAC does (f_perf ~0.86 on these seeds). When gradients still flowed
    through the target critics into the policy it scored ~0.31, a random policy's level."""
    from metapg_gp.scoring.evaluate import evaluate

    result = evaluate("walker_perf", "pendulum", seeds=[0], budget="quick", hurdle=False)
    assert result.status == "ok"
    assert result.scores["f_perf"] > 0.6
