"""`softnash power` simulates fixed-mode studies: an adaptive protocol is refused in one line (exit 2),
before any folder is made, rather than failing on its TUNE trials."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from softnash_study.cli import app

ADAPTIVE = Path(__file__).resolve().parents[2] / "protocols" / "softnash-adaptive.yaml"


def test_power_refuses_an_adaptive_protocol_and_writes_nothing(tmp_path):
    out = tmp_path / "power"
    result = CliRunner().invoke(app, ["power", str(ADAPTIVE), "--participants", "4", "--studies", "2", "--out", str(out),
                                      "--workers", "1"])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("Error: ") and result.stderr.count("\n") == 1
    assert "tuning: `softnash power` simulates studies of fixed modes" in result.stderr
    assert not out.exists()
