"""Protocol loading: every kind of bad file gets one line naming the field path, the value and the line.

Each case edits one line of a small valid protocol written below, computes the line
number it expects from that YAML text, and checks the message from the library and
from ``softnash validate`` (exit 2, ``Error: `` on stderr, one line, no traceback).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol, parse_protocol, protocol_json_schema
from softnash_study.config.yamlio import format_validation_error, parse_yaml
from softnash_study.errors import InputError, ProtocolError

ROOT = Path(__file__).resolve().parents[2]
# the bundled protocols (protocols/ also holds other example files, e.g. scripted answers)
BUNDLED = sorted(p for p in (ROOT / "protocols").glob("*.yaml") if re.search(r"^schema_version:", p.read_text(), re.M))

BASE = """\
# a small valid protocol for the tests
schema_version: 1
study:
  name: test-study
  seed: 3
trial:
  duration_s: 10
  sample_rate_hz: 1000
  fade_in_s: 0.5
  fade_out_s: 0.5
device:
  backend: sim
stylus:
  mass_kg: 0.3
  damping_Ns_per_m: 2.0
controller:
  Q_r: 4.0e5
  Q_r_velocity: 100.0
  R_r: 1.0
  S: 1.0
  alpha: 1.0
  human_command_gain_Ns_per_m: 1.5
  classic:
    stiffness_N_per_m: 600.0
    damping_Ns_per_m: 20.0
  human:
    Q_h: 2500.0
    R_h: 1.0
modes:
  - {name: CLASSIC, kind: classic}
  - {name: NASH_0, kind: softnash, tau: 0}
  - name: NASH_2
    kind: softnash
    tau: 2
  - {name: NASH_5, kind: softnash, tau: 5}
  - {name: NONE, kind: none}
safety:
  max_force_N: 10.0
  workspace:
    min_m: [-0.05, -0.06, -0.045]
    max_m: [0.05, 0.06, 0.045]
target:
  amplitude_m: [0.015, 0.025, 0.018]
  bandwidth_hz: 0.25
"""


def edit(old: str, new: str) -> str:
    """BASE with its one line containing ``old`` replaced by ``new`` (which may span lines or be empty)."""
    lines = BASE.splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if old in line]
    assert len(hits) == 1, f"{old!r} is not on exactly one line of BASE"
    lines[hits[0]] = new + ("\n" if new and not new.endswith("\n") else "")
    return "".join(lines)


def line_of(text: str, needle: str) -> int:
    """1-based number of the one line of ``text`` containing ``needle``."""
    hits = [i + 1 for i, line in enumerate(text.splitlines()) if needle in line]
    assert len(hits) == 1, f"{needle!r} is on lines {hits}"
    return hits[0]


runner = CliRunner()


def library_message(path: Path) -> str:
    with pytest.raises(ProtocolError) as info:
        load_protocol(path)
    return str(info.value)


def cli_message(path: Path) -> str:
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert result.stdout == ""
    err = result.stderr
    assert err.startswith("Error: ")
    assert err.count("\n") == 1 and err.endswith("\n"), repr(err)
    assert "Traceback" not in err
    return err[len("Error: "):].rstrip("\n")


@pytest.fixture(params=["library", "cli"])
def message_of(request, tmp_path):
    """``message_of(text)``: the one-line error for a protocol file holding ``text``, via the library or the CLI."""

    def get(text, *, name="p.yaml", raw: bytes = None):
        path = tmp_path / name
        path.write_bytes(raw if raw is not None else text.encode("utf-8"))
        return library_message(path) if request.param == "library" else cli_message(path)

    get.mode = request.param
    return get


def test_both_bundled_protocols_are_found():
    assert {"softnash-omega6.yaml", "quick.yaml"} <= {p.name for p in BUNDLED}


def test_base_is_valid():
    p = parse_protocol(BASE)
    assert p.mode_names == ["CLASSIC", "NASH_0", "NASH_2", "NASH_5", "NONE"]


# --------------------------------------------------------------------------- schema errors, one test per kind


def test_negative_tau(message_of):
    text = edit("tau: 5}", "  - {name: NASH_5, kind: softnash, tau: -1}")
    assert message_of(text) == f"modes[3].tau: must be >= 0, got -1 (line {line_of(text, 'tau: -1')})"


def test_negative_tau_in_block_style(message_of):
    text = edit("tau: 2", "    tau: -2.5")
    assert message_of(text) == f"modes[2].tau: must be >= 0, got -2.5 (line {line_of(text, 'tau: -2.5')})"


@pytest.mark.parametrize("value, shape", [("[1, 2]", "(2,)"), ("[[1, 0], [0, 1]]", "(2, 2)"), ("[1, 2, 3, 4]", "(4,)")])
def test_wrong_matrix_shape(message_of, value, shape):
    text = edit("Q_r: 4.0e5", f"  Q_r: {value}")
    n = line_of(text, "Q_r: [")
    msg = message_of(text)
    assert msg.startswith("controller.Q_r: ")
    assert f"found shape {shape}" in msg
    assert msg.endswith(f", got {value} (line {n})")


def test_ragged_matrix(message_of):
    text = edit("  S: 1.0", "  S: [[1, 0, 0], [0, 1]]")
    msg = message_of(text)
    assert msg == (f"controller.S: the rows of a matrix must all have the same length, got [[1, 0, 0], [0, 1]] "
                   f"(line {line_of(text, 'S: [[')})")


@pytest.mark.parametrize("field, value", [("R_r", "-1.0"), ("R_r", "0"), ("S", "[1, 0, -2]"),
                                          ("S", "[[1, 2, 0], [2, 1, 0], [0, 0, 1]]")])
def test_weight_not_positive_definite(message_of, field, value):
    text = edit(f"  {field}: 1.0", f"  {field}: {value}")
    n = line_of(text, f"{field}: {value}")
    msg = message_of(text)
    assert re.fullmatch(rf"controller\.{field}: must be positive definite \(smallest eigenvalue -?[0-9.e+-]+\), "
                        rf"got {re.escape(value)} \(line {n}\)", msg), msg


def test_weight_not_symmetric(message_of):
    text = edit("  S: 1.0", "  S: [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]")
    assert message_of(text) == (f"controller.S: must be symmetric, got [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]] "
                                f"(line {line_of(text, 'S: [[')})")


def test_missing_field(message_of):
    text = edit("mass_kg: 0.3", "")
    assert message_of(text) == f"stylus.mass_kg: required field is missing (line {line_of(text, 'stylus:')})"


def test_missing_nested_field(message_of):
    text = edit("R_h: 1.0", "")
    assert message_of(text) == f"controller.human.R_h: required field is missing (line {line_of(text, 'human:')})"


def test_several_missing_fields_are_named_together(message_of):
    text = edit("R_r: 1.0", "").replace("  S: 1.0\n", "")
    assert message_of(text) == f"controller: required fields are missing: R_r, S (line {line_of(text, 'controller:')})"


def test_emptied_section(message_of):
    text = edit("damping_Ns_per_m: 2.0", "").replace("  mass_kg: 0.3\n", "")
    assert message_of(text) == f"stylus: must be a mapping (key: value pairs), got null (line {line_of(text, 'stylus:')})"


def test_only_modes_names_every_missing_section(message_of):
    msg = message_of("modes:\n")
    assert msg == "(root): required fields are missing: study, trial, stylus, controller, safety, target (line 1) (+1 more: modes)"


def test_unknown_key(message_of):
    text = edit("mass_kg: 0.3", "  mass_kg: 0.3\n  colour: red")
    assert message_of(text) == (f"stylus.colour: unknown key (not in the protocol schema), got red "
                                f"(line {line_of(text, 'colour')}); allowed keys: mass_kg, damping_Ns_per_m")


def test_misspelt_key_suggests_the_missing_one(message_of):
    text = edit("duration_s: 10", "  duraton_s: 10")
    n = line_of(text, "duraton_s")
    assert message_of(text) == (f"trial.duraton_s: unknown key (not in the protocol schema), got 10 (line {n}); "
                                f"did you mean duration_s? (+1 more: trial.duration_s)")


def test_unknown_key_in_a_mode(message_of):
    text = edit("tau: 5}", "  - {name: NASH_5, kind: softnash, tau: 5, softness: 2}")
    n = line_of(text, "softness")
    assert message_of(text) == (f"modes[3].softness: unknown key (not in the protocol schema), got 2 (line {n}); "
                                "allowed keys: name, kind, tau, overrides")


@pytest.mark.parametrize("old, new, path, reason, value", [
    ("duration_s: 10", "  duration_s: long", "trial.duration_s", "must be a number", "long"),
    ("seed: 3", "  seed: seven", "study.seed", "must be an integer", "seven"),
    ("seed: 3", "  seed: 1.5", "study.seed", "must be an integer", "1.5"),
    ("backend: sim", "  backend: omega7", "device.backend", "must be 'sim', 'omega6' or 'mouse'", "omega7"),
    ("name: test-study", "  name: [a, b]", "study.name", "must be a string", '["a", "b"]'),
    ("  S: 1.0", "  S: abc", "controller.S", "must be a number, a list of numbers or a list of lists of numbers", "abc"),
    ("  S: 1.0", "  S: null", "controller.S", "must be a number, a list of numbers or a list of lists of numbers", "null"),
    ("mass_kg: 0.3", "  mass_kg: heavy", "stylus.mass_kg", "must be a number or a list of numbers", "heavy"),
    ("{name: NONE, kind: none}", "  - NONE", "modes[4]", "must be a mapping (key: value pairs)", "NONE"),
    ("kind: none}", "  - {name: NONE, kind: nothing}", "modes[4].kind", "must be 'softnash', 'classic' or 'none'", "nothing"),
    ("max_force_N: 10.0", "  max_force_N: ten", "safety.max_force_N", "must be a number", "ten"),
])
def test_wrong_type(message_of, old, new, path, reason, value):
    text = edit(old, new)
    n = line_of(text, new.strip())
    assert message_of(text) == f"{path}: {reason}, got {value} (line {n})"


def test_union_weight_names_the_bad_element(message_of):
    text = edit("  S: 1.0", "  S: [1, a, 3]")
    assert message_of(text) == f"controller.S[1]: must be a number, got a (line {line_of(text, 'S: [1, a')})"


def test_union_matrix_names_the_bad_entry(message_of):
    text = edit("  S: 1.0", "  S:\n    - [1, 0, 0]\n    - [0, 1, 0]\n    - [0, 0, x]")
    assert message_of(text) == f"controller.S[2][2]: must be a number, got x (line {line_of(text, '[0, 0, x]')})"


def test_duplicate_mode_names_name_the_value(message_of):
    text = edit("tau: 5}", "  - {name: NASH_0, kind: softnash, tau: 5}")
    msg = message_of(text)
    assert "unique" in msg and "NASH_0" in msg and re.search(r"\(line \d+\)$", msg)


def test_duplicate_mode_names_point_at_the_duplicate(message_of):
    text = edit("tau: 5}", "  - {name: NASH_0, kind: softnash, tau: 5}")
    n = line_of(text, "tau: 5}")
    assert re.fullmatch(rf"modes\[3\]\.name: must be unique.*, got NASH_0 \(line {n}\)", message_of(text))


def test_max_force_above_the_device_limit(message_of):
    text = edit("max_force_N: 10.0", "  max_force_N: 15.0")
    assert message_of(text) == (f"safety.max_force_N: must not exceed the sim limit of 12.0 N, got 15.0 "
                                f"(line {line_of(text, 'max_force_N')})")


def test_tau_on_a_classic_mode(message_of):
    text = edit("kind: classic}", "  - {name: CLASSIC, kind: classic, tau: 1}")
    assert message_of(text) == (f"modes[0].tau: applies only to softnash modes, not to kind 'classic', got 1 "
                                f"(line {line_of(text, 'kind: classic')})")


def test_tau_missing_on_a_softnash_mode(message_of):
    text = edit("tau: 5}", "  - {name: NASH_5, kind: softnash}")
    assert message_of(text) == f"modes[3]: tau is required for a softnash mode (line {line_of(text, 'NASH_5')})"


def test_fades_longer_than_the_trial(message_of):
    text = edit("fade_in_s: 0.5", "  fade_in_s: 9.8")
    assert message_of(text) == (f"trial: fade_in_s + fade_out_s must not exceed duration_s, got 9.8 + 0.5 > 10.0 "
                                f"(line {line_of(text, 'trial:')})")


def test_workspace_corners(message_of):
    text = edit("min_m:", "    min_m: [0.06, -0.06, -0.045]")
    assert message_of(text) == (f"safety.workspace.min_m[0]: must be < max_m[0], got 0.06 >= 0.05 "
                                f"(line {line_of(text, 'min_m')})")


def test_vector_of_the_wrong_length(message_of):
    text = edit("min_m:", "    min_m: [-0.05, -0.06]")
    assert message_of(text) == f"safety.workspace.min_m: must have at least 3 items, got [-0.05, -0.06] (line {line_of(text, 'min_m')})"


def test_bound_on_a_nested_field(message_of):
    text = edit("stiffness_N_per_m", "    stiffness_N_per_m: -600")
    assert message_of(text) == (f"controller.classic.stiffness_N_per_m: must be > 0, got -600 "
                                f"(line {line_of(text, 'stiffness_N_per_m')})")


def test_empty_mode_list(message_of):
    text = BASE.split("modes:\n")[0] + "modes: []\n" + BASE.split("  - {name: NONE, kind: none}\n")[1]
    assert message_of(text) == f"modes: must have at least 1 item, got [] (line {line_of(text, 'modes: []')})"


def test_further_errors_are_counted(message_of):
    text = edit("seed: 3", "  seed: -1").replace("duration_s: 10", "duration_s: -3")
    assert message_of(text) == f"study.seed: must be >= 0, got -1 (line {line_of(text, 'seed')}) (+1 more: trial.duration_s)"


def test_a_value_with_a_newline_stays_on_one_line(message_of):
    text = edit("seed: 3", '  seed: "3\\n4"')
    assert message_of(text) == f'study.seed: must be an integer, got "3\\n4" (line {line_of(text, "seed")})'


def test_long_values_are_shortened(message_of):
    text = edit("seed: 3", "  seed: " + "x" * 200)
    msg = message_of(text)
    assert len(msg) < 120 and msg.startswith("study.seed: must be an integer, got xxx") and "..." in msg


def test_invalid_override_is_a_one_line_error(tmp_path):
    """Override weights are checked when the protocol loads, with the field path and the line."""
    text = edit("tau: 5}", "  - {name: NASH_5, kind: softnash, tau: 5, overrides: {R_r: -1}}")
    path = tmp_path / "p.yaml"
    path.write_text(text)
    n = line_of(text, "overrides")
    expected = f"modes[3].overrides.R_r: must be positive definite (smallest eigenvalue -1), got -1 (line {n})"
    with pytest.raises(ProtocolError) as info:
        load_protocol(path)
    assert str(info.value) == expected
    assert cli_message(path) == expected


# --------------------------------------------------------------------------- file-level errors


def test_yaml_syntax_error(message_of, tmp_path):
    text = edit("mass_kg: 0.3", "  mass_kg: [0.3")
    msg = message_of(text)
    assert msg.startswith(str(tmp_path / "p.yaml") + ": YAML syntax error: ")
    m = re.search(r"\(line (\d+), column (\d+)\)$", msg)
    assert m and int(m.group(1)) == line_of(text, "mass_kg: [0.3") + 1  # the parser notices on the next line


def test_tab_indentation(message_of, tmp_path):
    text = edit("mass_kg: 0.3", "\tmass_kg: 0.3")
    msg = message_of(text)
    assert msg.startswith(f"{tmp_path / 'p.yaml'}: YAML syntax error: found character '\\t'")
    assert msg.endswith(f"(line {line_of(text, 'mass_kg')}, column 1)")


def test_duplicate_yaml_key(message_of, tmp_path):
    text = edit("mass_kg: 0.3", "  mass_kg: 0.3\n  mass_kg: 0.4")
    first, second = [i + 1 for i, line in enumerate(text.splitlines()) if "mass_kg" in line]
    assert message_of(text) == f"{tmp_path / 'p.yaml'}: stylus.mass_kg: duplicate key (first at line {first}) (line {second})"


def test_unsupported_yaml_tag(message_of):
    text = BASE + "population: !!python/object:os.system {}\n"
    msg = message_of(text)
    assert "YAML error: could not determine a constructor" in msg
    assert msg.endswith(f"(line {line_of(text, 'population')}, column 13)")


def test_invalid_yaml_value(message_of):
    text = edit("name: test-study", "  name: 2020-13-45")
    assert "YAML error: invalid value: month must be in 1..12" in message_of(text)


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n"])
def test_empty_file(message_of, tmp_path, text):
    assert message_of(text) == f"{tmp_path / 'p.yaml'}: empty protocol file"


@pytest.mark.parametrize("text, kind", [("- 1\n- 2\n", "list"), ("42\n", "int"), ("just text\n", "str")])
def test_non_mapping_top_level(message_of, tmp_path, text, kind):
    assert message_of(text) == f"{tmp_path / 'p.yaml'}: a protocol must be a YAML mapping at the top level, got {kind}"


def test_binary_file(message_of, tmp_path):
    assert message_of("", raw=b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR") == f"{tmp_path / 'p.yaml'}: binary data, not a YAML protocol file"


def test_not_utf8(message_of, tmp_path):
    assert message_of("", raw=b"study: caf\xe9\n") == f"{tmp_path / 'p.yaml'}: not UTF-8 text (byte 10), not a YAML protocol file"


def test_utf8_bom_is_accepted(tmp_path):
    path = tmp_path / "bom.yaml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.encode())
    assert load_protocol(path).protocol.study.name == "test-study"


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    assert library_message(path) == f"{path}: no such protocol file"
    assert cli_message(path) == f"{path}: no such protocol file"


def test_directory(tmp_path):
    assert library_message(tmp_path) == f"{tmp_path}: is a directory, not a protocol file"
    assert cli_message(tmp_path) == f"{tmp_path}: is a directory, not a protocol file"


def test_unreadable_file(tmp_path, monkeypatch):
    path = tmp_path / "locked.yaml"
    path.write_text(BASE)
    real = Path.read_bytes

    def deny(self):
        if self == path:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(Path, "read_bytes", deny)
    assert library_message(path) == f"{path}: cannot read protocol file: permission denied"
    assert cli_message(path) == f"{path}: cannot read protocol file: permission denied"


@pytest.mark.parametrize("text, value", [("4.0e5", 4.0e5), ("1e5", 1e5), ("1e-3", 1e-3), ("-.5", -0.5), ("1.0e+2", 100.0),
                                         ("60", 60), ("0.5", 0.5), ("1.2.3", "1.2.3"), ("e5", "e5")])
def test_yaml_12_numbers(text, value):
    """Exponent floats without a dot or an exponent sign are numbers (YAML 1.2), not strings (PyYAML's 1.1)."""
    data, _ = parse_yaml(f"x: {text}\n", source="t.yaml")
    assert data["x"] == value and type(data["x"]) is type(value)


def test_protocol_error_is_an_input_error():
    assert issubclass(ProtocolError, InputError) and ProtocolError.exit_code == 2


# --------------------------------------------------------------------------- valid files, hash, schema


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_protocols_validate(path):
    lp = load_protocol(path)
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    assert f"sha256         {lp.sha256}" in result.stdout
    assert ", ".join(lp.protocol.mode_names) in result.stdout
    assert f"{lp.protocol.safety.max_force_N:g} N" in result.stdout


def test_bundled_study_is_the_papers():
    p = load_protocol(ROOT / "protocols" / "softnash-omega6.yaml").protocol
    assert p.mode_names == ["CLASSIC", "NASH_0", "NASH_1", "NASH_2", "NASH_3", "NASH_5", "NASH_8", "NONE"]
    assert all(m.tau == int(m.name.split("_")[1]) for m in p.modes if m.kind == "softnash")
    assert p.trial.duration_s == 60 and p.trial.sample_rate_hz == 1000
    assert p.safety.max_force_N <= 12.0


def test_hash_ignores_comments_and_order_but_not_settings():
    a = parse_protocol(BASE)
    reordered = "# another comment\n" + BASE.replace("  fade_in_s: 0.5\n  fade_out_s: 0.5\n", "  fade_out_s: 0.5\n  fade_in_s: 0.5\n")
    changed = BASE.replace("seed: 3", "seed: 4")
    from softnash_study.config.protocol import protocol_sha256

    assert protocol_sha256(a) == protocol_sha256(parse_protocol(reordered))
    assert protocol_sha256(a) != protocol_sha256(parse_protocol(changed))


def test_protocol_schema_command_prints_a_json_schema():
    result = runner.invoke(app, ["protocol", "schema"])
    assert result.exit_code == 0
    schema = json.loads(result.stdout)
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert "modes" in schema["properties"] and "modes" in schema["required"]
    assert schema == json.loads(json.dumps(protocol_json_schema()))


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_protocols_satisfy_the_json_schema(path):
    """As an editor reads the file (YAML 1.2: 4.0e5 is a number), the bundled files satisfy the JSON Schema."""
    jsonschema = pytest.importorskip("jsonschema")
    data, _ = parse_yaml(path.read_text(), source=str(path))
    jsonschema.validate(data, protocol_json_schema())


def test_json_schema_refuses_an_unknown_key():
    jsonschema = pytest.importorskip("jsonschema")
    data, _ = parse_yaml(edit("mass_kg: 0.3", "  mass_kg: 0.3\n  colour: red"), source="p.yaml")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(data, protocol_json_schema())


# --------------------------------------------------------------------------- the formatter's conventions


class _Item(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str
    size: float = 1.0


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid")
    items: list[_Item]

    @model_validator(mode="after")
    def _unique(self):
        names = [i.name for i in self.items]
        for j, n in enumerate(names):
            if n in names[:j]:
                raise ValueError(f"items[{j}].name: must be unique (also items[{names.index(n)}].name)")
        return self


DOC = """\
items:
  - name: a
  - name: b
    size: 2
  - name: a
"""


def _format(text, **kw):
    data, root = parse_yaml(text, source="d.yaml")
    with pytest.raises(ValidationError) as info:
        _Doc.model_validate(data)
    return format_validation_error(info.value, root, **kw)


def test_a_model_check_naming_its_field_is_reported_there():
    assert _format(DOC) == "items[2].name: must be unique (also items[0].name), got a (line 5)"


def test_unknown_key_hint_from_the_model():
    text = DOC.replace("    size: 2", "    sise: 2")
    assert _format(text, model=_Doc) == ("items[1].sise: unknown key (not in the protocol schema), got 2 (line 4); "
                                         "did you mean size?")
    assert _format(text.replace("sise", "colour"), model=_Doc, schema="doc") == (
        "items[1].colour: unknown key (not in the doc schema), got 2 (line 4); allowed keys: name, size")


def test_prefix_and_missing_line_without_a_tree():
    with pytest.raises(ValidationError) as info:
        _Doc.model_validate({"items": [{"size": 1}]})
    assert format_validation_error(info.value, None, prefix="x.") == "x.items[0].name: required field is missing"
