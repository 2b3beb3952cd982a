"""The protocol's optional ``analysis:`` block (planned contrasts of softnash power)."""

from __future__ import annotations

import pytest

from softnash_study.analysis.planned import planned_contrasts
from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.errors import ProtocolError

BASE = open("protocols/softnash-omega6.yaml").read()


def _with(block: str):
    return parse_protocol(BASE + block, source="p.yaml")


def test_planned_contrasts_are_read_with_the_default_reference():
    p = _with("analysis:\n  contrasts:\n"
              "    - {metric: conflict_J, mode: NASH_2, direction: lower}\n"
              "    - {metric: rms_mm, mode: NASH_2, equivalence_margin: 0.5}\n"
              "    - {metric: rms_mm, mode: NASH_8, reference: NASH_0, direction: higher}\n")
    cs = planned_contrasts(p)
    assert [(c.metric, c.mode, c.reference, c.direction, c.margin) for c in cs] == [
        ("conflict_J", "NASH_2", "CLASSIC", "lower", None), ("rms_mm", "NASH_2", "CLASSIC", None, 0.5),
        ("rms_mm", "NASH_8", "NASH_0", "higher", None)]
    assert {c.family for c in cs} == {"planned"}


def test_without_the_block_every_mode_is_compared_with_classic_on_every_metric():
    p = load_protocol("protocols/softnash-omega6.yaml").protocol
    cs = planned_contrasts(p)
    others = [m for m in p.mode_names if m != "CLASSIC"]
    for metric in ("rms_mm", "conflict_J", "balanced_score"):
        assert [c.mode for c in cs if c.metric == metric] == others
    assert [c.mode for c in cs if c.metric == "nfi"] == [m for m in others if m != "NONE"]  # no force: NFI undefined
    assert all(c.reference == "CLASSIC" and c.direction is None and c.family == c.metric for c in cs)


def test_an_absent_block_keeps_the_protocol_hash():
    """Schedules and data files made before the block existed still match their protocol."""
    lp = load_protocol("protocols/softnash-omega6.yaml")
    sched = open("schedules/softnash-omega6-n12.yaml").read()
    assert f"protocol_sha256: {lp.sha256}" in sched
    assert _with("analysis:\n  contrasts:\n    - {metric: rms_mm, mode: NASH_2, direction: lower}\n") != lp.protocol


@pytest.mark.parametrize("block,message", [
    ("    - {metric: conflict_J, mode: NASH_9, direction: lower}\n",
     "analysis.contrasts[0].mode: must be a mode of the protocol (CLASSIC, NASH_0"),
    ("    - {metric: nfi, mode: NONE, direction: lower}\n",
     "analysis.contrasts[0].mode: NFI is undefined for a mode without force"),
    ("    - {metric: rms, mode: NASH_2, direction: lower}\n", "analysis.contrasts[0].metric: must be 'rms_mm'"),
    ("    - {metric: rms_mm, mode: NASH_2, direction: lower, equivalence_margin: 1}\n",
     "analysis.contrasts[0]: give exactly one of direction (lower/higher) or equivalence_margin"),
    ("    - {metric: rms_mm, mode: NASH_2}\n", "analysis.contrasts[0]: give exactly one of"),
    ("    - {metric: rms_mm, mode: NASH_2, direction: down}\n", "analysis.contrasts[0].direction: must be 'lower' or"),
    ("    - {metric: rms_mm, mode: NASH_2, equivalence_margin: -1}\n",
     "analysis.contrasts[0].equivalence_margin: must be > 0, got -1"),
    ("    - {metric: rms_mm, mode: CLASSIC, direction: lower}\n",
     "analysis.contrasts[0].mode: must differ from its reference (CLASSIC), got CLASSIC"),
    ("    - {metric: rms_mm, mode: NASH_2, direction: lower, referenc: NONE}\n",
     "analysis.contrasts[0].referenc: unknown key"),
])
def test_a_bad_contrast_is_one_line_naming_the_field(block, message):
    with pytest.raises(ProtocolError) as e:
        _with("analysis:\n  contrasts:\n" + block)
    text = str(e.value)
    line = BASE.count("\n") + 3  # the block's contrast line, after the protocol's own lines
    assert message in text and "\n" not in text and f"(line {line})" in text, text


def test_an_unknown_default_reference_names_the_block_field():
    with pytest.raises(ProtocolError, match=r"^analysis\.reference: must be a mode of the protocol .*got FOO"):
        _with("analysis:\n  reference: FOO\n  contrasts:\n    - {metric: rms_mm, mode: NASH_2, direction: lower}\n")
