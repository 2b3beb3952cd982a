"""Until sessions run the tuning block, run refuses an adaptive protocol (one line, exit 2); simulate runs it."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from softnash_study.cli import app

ADAPTIVE = Path(__file__).resolve().parents[2] / "protocols" / "softnash-adaptive.yaml"


@pytest.mark.parametrize("argv", [["run", str(ADAPTIVE), "--participant", "P01", "--device", "sim", "--no-display"]])
def test_adaptive_protocol_is_refused_and_nothing_is_written(tmp_path, argv):
    result = CliRunner().invoke(app, argv + ["--data", str(tmp_path / "data")])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("Error: ") and result.stderr.count("\n") == 1
    assert "tuning: adaptive protocols are not run by" in result.stderr
    assert not (tmp_path / "data").exists() or not any((tmp_path / "data").iterdir())
