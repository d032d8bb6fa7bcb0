"""The config of a new run (``metapg evolve``): :func:`resolve_config` merges preset < TOML file
< overrides, pins the protocol, and refuses a bad value with one line."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import SURROGATE
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.errors import MetaPGError
from metapg_gp.scoring.budgets import get_budget
from metapg_gp.search.presets import DEFAULT_PRESET, get_preset, resolve_config
from metapg_gp.search.store import RunStore

EVALUATOR = SURROGATE[1]


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "run.toml"
    path.write_text(text)
    return path


def test_default_is_the_default_preset_with_its_protocol_pinned() -> None:
    config = resolve_config()
    preset = get_preset(DEFAULT_PRESET).config()
    protocol = get_budget(preset.budget).spec(preset.env).protocol
    assert protocol is not None
    assert config == preset.with_(protocol=protocol)


def test_preset_then_toml_then_overrides(tmp_path: Path) -> None:
    toml = _toml(tmp_path, "population = 5\nkappa = 0.5\nhurdle = false\n")
    config = resolve_config("cartpole-paper", toml=toml,
                            overrides={"kappa": 0.25, "seed": 3, "generations": None})
    preset = get_preset("cartpole-paper")
    assert (config.env, config.budget, config.max_evaluations, config.preset) == \
        (preset.env, preset.budget, preset.max_evaluations, "cartpole-paper")  # the preset's
    assert (config.population, config.hurdle) == (5, False)  # the file's, over the preset
    assert (config.kappa, config.seed) == (0.25, 3)  # the overrides, over the file
    assert config.generations is None  # a None override changes nothing


def test_seeds_size_the_preset_and_a_file_seed_list_wins(tmp_path: Path) -> None:
    config = resolve_config(seeds=3)
    assert (config.train_seeds, config.validation_seeds, config.test_seeds) == \
        ((0, 1, 2), (1000, 1001, 1002), (2000, 2001, 2002))
    config = resolve_config(seeds=3, toml=_toml(tmp_path, "train_seeds = [7]\n"))
    assert config.train_seeds == (7,) and config.validation_seeds == (1000, 1001, 1002)


def test_overrides_are_coerced_like_the_file() -> None:
    config = resolve_config(overrides={"objectives": [["f_perf_adj", 1]], "kappa": 2,
                                       "cache_from": []})
    assert config.objectives == (("f_perf_adj", 1.0),) and config.kappa == 2.0
    assert config.cache_from == ()


def test_a_named_protocol_wins_over_the_budgets_default() -> None:
    paper = get_budget("quick").spec("pendulum", protocol="paper").protocol
    assert paper != resolve_config().protocol  # quick keeps Pendulum's short episodes
    assert resolve_config(overrides={"protocol": "paper"}).protocol == paper


@pytest.mark.parametrize(("kwargs", "expected"), [
    ({"preset": "nope"}, "unknown preset 'nope'"),
    ({"seeds": 0}, "number of seeds must be in 1..1000, got 0"),
    ({"overrides": {"populaton": 4}}, "overrides: unknown setting 'populaton'"),
    ({"overrides": {"population": "4"}}, "overrides: setting 'population' must be an integer"),
    ({"overrides": {"population": 0}}, "population must be at least 1, got 0"),
    ({"overrides": {"env": "moon"}}, "unknown env 'moon'"),
    ({"overrides": {"budget": "huge"}}, "huge"),
    ({"overrides": {"protocol": "nope"}}, "unknown protocol"),
    ({"overrides": {"hurdle_env": "moon"}}, "unknown env 'moon'"),
    ({"overrides": {"evaluator": "nowhere:evaluate"}}, "cannot be loaded"),
    ({"overrides": {"cache_from": ("{missing}",)}}, "does not exist"),
    ({"toml": "{missing}.toml"}, "cannot read config file"),
    ({"toml": "{bad_toml}"}, "is not valid TOML"),
    ({"toml": "{bad_setting}"}, "setting 'population' must be an integer"),
])
def test_bad_values_are_one_line(kwargs: dict, expected: str, tmp_path: Path) -> None:
    (tmp_path / "bad.toml").write_text("population = \n")
    (tmp_path / "setting.toml").write_text("population = 'five'\n")
    fill = {"{missing}": str(tmp_path / "missing"), "{bad_toml}": str(tmp_path / "bad.toml"),
            "{bad_setting}": str(tmp_path / "setting.toml")}

    def filled(value: object) -> object:
        if isinstance(value, str):
            return next((value.replace(k, v) for k, v in fill.items() if k in value), value)
        if isinstance(value, tuple):
            return tuple(filled(v) for v in value)
        if isinstance(value, dict):
            return {k: filled(v) for k, v in value.items()}
        return value

    with pytest.raises(MetaPGError) as info:
        resolve_config(**filled(kwargs))  # type: ignore[arg-type]
    lines = str(info.value).strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines


def test_cache_from_must_be_a_run_store(tmp_path: Path) -> None:
    with RunStore.create(tmp_path / "other", resolve_config().to_dict()):
        pass
    config = resolve_config(overrides={"cache_from": (str(tmp_path / "other"),),
                                       "evaluator": EVALUATOR})
    assert config.cache_from == (str(tmp_path / "other"),)


def test_evolve_stores_the_resolved_config(tmp_path: Path) -> None:
    toml = _toml(tmp_path, "population = 3\nkappa = 0.5\n")
    d = tmp_path / "run"
    r = CliRunner().invoke(app, ["evolve", "--config", str(toml), "--generations", "0",
                                 "--seeds", "1", "--kappa", "0.75", "--run-dir", str(d),
                                 "--backend", "serial", "--quiet", *SURROGATE])
    assert r.exit_code == 0, r.output
    expected = resolve_config(seeds=1, toml=toml, overrides={
        "generations": 0, "kappa": 0.75, "evaluator": EVALUATOR})
    with RunStore.open(d, readonly=True) as store:
        assert store.config == expected.to_dict()
