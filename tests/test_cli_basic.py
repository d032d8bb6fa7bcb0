"""`metapg zoo` and `metapg show`: output, and one-line errors with a non-zero exit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.zoo import ZOO, sac

runner = CliRunner()


def test_zoo_lists_every_entry() -> None:
    result = runner.invoke(app, ["zoo"])
    assert result.exit_code == 0
    assert all(name in result.output for name in ZOO)


def test_show_name_latex_diff_json(tmp_path: Path) -> None:
    out = runner.invoke(app, ["show", "cartpole_gen", "--diff"])
    assert out.exit_code == 0 and "atan" in out.output and "L_π" in out.output
    out = runner.invoke(app, ["show", "sac", "--latex"])
    assert out.exit_code == 0 and r"\mathbb{E}" in out.output
    out = runner.invoke(app, ["show", "sac", "--json"])
    path = tmp_path / "g.json"
    path.write_text(out.output)
    out = runner.invoke(app, ["show", str(path)])
    assert out.exit_code == 0 and "log π(ã_{t}|s_t)" in out.output
    assert path.read_text().strip() == sac().to_json(indent=2)


def test_bad_input_is_one_line_and_nonzero(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"nodes": [{"op": "policy"}]}')
    for args in (["show", "nope"], ["show", str(bad)], ["show", str(tmp_path / "missing.json")]):
        proc = subprocess.run([sys.executable, "-m", "metapg_gp.cli", *args],
                              capture_output=True, text=True)
        assert proc.returncode != 0
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
        assert "Traceback" not in proc.stderr
