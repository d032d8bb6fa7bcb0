"""Budgets refuse what every evaluation would later fail on."""

from __future__ import annotations

import pytest

from metapg_gp.errors import ConfigError
from metapg_gp.scoring.budgets import BUDGETS, Budget, Hurdle


def test_unknown_hyperparameter_is_refused_when_the_budget_is_built() -> None:
    with pytest.raises(ConfigError, match=r"unknown hyperparameter 'hidden_sizes'; expected "
                                          r"one of: gamma, .*hidden"):
        Budget(name="x", hyperparams={"hidden_sizes": (8, 8)})


def test_unknown_hurdle_hyperparameter_is_refused() -> None:
    with pytest.raises(ConfigError, match="hurdle: unknown hyperparameter 'lr'"):
        Budget(name="x", hurdle=Hurdle(hyperparams={"lr": 1e-3}))


def test_registered_budgets_pass_the_check() -> None:
    for budget in BUDGETS.values():
        Budget(name=budget.name + "-copy", hyperparams=dict(budget.hyperparams),
               hurdle=budget.hurdle)



def test_budget_values_are_checked() -> None:
    with pytest.raises(ConfigError, match="eval_episodes"):
        Budget(name="b", eval_episodes=0)
    with pytest.raises(ConfigError, match="training episodes"):
        Budget(name="b", train_episodes={"pendulum": 0})


def test_an_env_specific_budget_refuses_other_envs() -> None:
    from metapg_gp.scoring.budgets import get_budget

    plan = get_budget("walker-small-60")
    walker = plan.spec("walker")
    assert plan.episodes(walker) == 60 and plan.hp(walker).hidden == (64, 64)
    assert get_budget("walker-paper-50").hp(walker).hidden == (256, 256)
    with pytest.raises(ConfigError, match="'walker-small-60' is made for walker, not 'pendulum'"):
        plan.spec("pendulum")
