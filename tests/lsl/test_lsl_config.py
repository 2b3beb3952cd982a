"""The protocol's lsl block: schema, one-line errors, and the hash of protocols that do not use it."""

from __future__ import annotations

from pathlib import Path

import pytest

from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.errors import ProtocolError

ROOT = Path(__file__).resolve().parents[2]
QUICK = (ROOT / "protocols" / "quick.yaml").read_text()


@pytest.mark.parametrize("block, message", [
    ("lsl:\n  record:\n    - {required: false}\n", "lsl.record[0]: give the stream's name, its type, or both"),
    ("lsl:\n  wait_s: 0\n", "lsl.wait_s: must be > 0, got 0"),
    ("lsl:\n  record:\n    - {name: \"a'b\"}\n", "lsl.record[0].name: must not contain a quote"),
    ("lsl:\n  recrod: []\n", "lsl.recrod"),
])
def test_bad_lsl_blocks_give_one_line_errors(block, message):
    with pytest.raises(ProtocolError) as e:
        parse_protocol(QUICK + block, source="q.yaml")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_lsl_block_parses_and_an_unused_block_leaves_the_hash_alone(tmp_path):
    p = parse_protocol(QUICK + "lsl:\n  wait_s: 3\n  record:\n    - {name: amp, type: EMG}\n    - {type: Gaze, required: false}\n")
    assert p.lsl.enabled and p.lsl.wait_s == 3
    assert [(r.name, r.type, r.required) for r in p.lsl.record] == [("amp", "EMG", True), (None, "Gaze", False)]
    (tmp_path / "a.yaml").write_text(QUICK)
    (tmp_path / "b.yaml").write_text(QUICK + "lsl:\n  enabled: false\n")
    a, b = load_protocol(tmp_path / "a.yaml"), load_protocol(tmp_path / "b.yaml")
    assert a.protocol.lsl is None
    assert a.sha256 == load_protocol(ROOT / "protocols" / "quick.yaml").sha256
    assert a.sha256 != b.sha256  # a block that is there is an effective setting
