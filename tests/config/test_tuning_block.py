"""The optional tuning: block: validated with one-line errors naming the field, and in the JSON Schema."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol, parse_protocol, protocol_json_schema, protocol_sha256
from softnash_study.config.yamlio import parse_yaml
from softnash_study.errors import ProtocolError

ROOT = Path(__file__).resolve().parents[2]
ADAPTIVE = ROOT / "protocols" / "softnash-adaptive.yaml"
QUICK = ROOT / "protocols" / "quick.yaml"


def _with(edit) -> str:
    data, _ = parse_yaml(ADAPTIVE.read_text(), source="adaptive")
    edit(data["tuning"])
    return yaml.safe_dump(data, sort_keys=False)


def test_bundled_adaptive_protocol_is_valid():
    p = load_protocol(ADAPTIVE).protocol
    assert p.tuning.tuning_trials == 10 and p.tuning.parameter.log_scale
    assert p.tuning.comparison_mode in p.mode_names
    assert set(p.tuning.ratings) <= {q.name for q in p.questionnaires}


def test_protocols_without_the_block_keep_their_hash():
    """An absent tuning block is left out of the canonical form, so old files keep their hash."""
    loaded = load_protocol(QUICK)
    assert loaded.protocol.tuning is None
    assert '"tuning"' not in loaded.protocol.model_dump_json(exclude_none=True)
    assert loaded.sha256 == protocol_sha256(parse_protocol(QUICK.read_text()))


@pytest.mark.parametrize("edit, message", [
    (lambda t: t["objective"].update({"speed": {"weight": 1, "scale": 1}}), "unknown objective term 'speed'"),
    (lambda t: t.update(comparison_mode="NASH_9"), "tuning.comparison_mode: must name one of the modes (CLASSIC, NASH_2), got 'NASH_9' (line "),
    (lambda t: t["parameter"].update(range=[0.0, 10.0]), "tuning.parameter.range: must have low > 0 with log_scale, got [0.0, 10.0] (line "),
    (lambda t: t["parameter"].update(range=[5.0, 1.0]), "must be [low, high] with low <= high"),
    (lambda t: t["acquisition"].update(initial_trials=11), "tuning.acquisition.initial_trials: must not exceed tuning_trials (10), got 11 (line "),
    (lambda t: t["objective"]["tlx"].pop("scale"), "scale is required with normalise: scale"),
    (lambda t: t["objective"]["rms_mm"].update(weight=0), "must be finite and non-zero"),
    (lambda t: t["acquisition"].update(method="pi"), "tuning.acquisition.method"),
    (lambda t: t.update(seeds=3), "tuning.seeds"),
])
def test_bad_tuning_block_is_one_line_naming_the_field(tmp_path, edit, message):
    path = tmp_path / "p.yaml"
    path.write_text(_with(edit))
    with pytest.raises(ProtocolError) as exc:
        load_protocol(path)
    assert message in str(exc.value) and "\n" not in str(exc.value)
    result = CliRunner().invoke(app, ["validate", str(path)])
    assert result.exit_code == 2 and result.stderr.startswith("Error: ") and result.stderr.count("\n") == 1
    assert message in result.stderr and "Traceback" not in result.stderr


def test_rating_term_needs_its_questionnaire(tmp_path):
    data, _ = parse_yaml(ADAPTIVE.read_text(), source="adaptive")
    data["questionnaires"] = [{"name": "soas"}]
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ProtocolError, match="tuning.objective.tlx: needs the questionnaire 'tlx'"):
        load_protocol(path)


def test_json_schema_covers_the_block():
    jsonschema = pytest.importorskip("jsonschema")
    schema = protocol_json_schema()
    data, _ = parse_yaml(ADAPTIVE.read_text(), source="adaptive")
    jsonschema.validate(data, schema)
    data["tuning"]["acquisition"]["method"] = "pi"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(data, schema)
