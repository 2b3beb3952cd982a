"""Questionnaires: item data, scoring, terminal administration (piped and under a pty), scripted answers."""

from __future__ import annotations

import io
import json
import math
import sys
import textwrap
from pathlib import Path

import pytest

from softnash_study.config.protocol import load_protocol
from softnash_study.errors import AnswersError, InputError, ProtocolError, SessionInterrupted
from softnash_study.questionnaires import (
    Questionnaire,
    QuestionnaireError,
    QuestionnaireInterrupted,
    ScriptedAnswers,
    administer,
    builtin_questionnaire,
    load_questionnaires,
    score,
    scored_values,
)

REPO = Path(__file__).resolve().parents[2]
SOAS = builtin_questionnaire("soas")
TLX = builtin_questionnaire("tlx")


def custom(**overrides) -> Questionnaire:
    data = {
        "name": "mini",
        "title": "Mini",
        "scale": {"min": 1, "max": 5, "step": 1, "anchors": {1: "Never", 5: "Always"}},
        "items": [{"id": "m_a", "text": "A"}, {"id": "m_b", "text": "B", "reverse": True}, {"id": "m_c", "text": "C"}],
    }
    data.update(overrides)
    return Questionnaire.model_validate(data)


# --------------------------------------------------------------------------- built-in items


def test_builtin_soas_definition():
    assert SOAS.name == "soas"
    assert SOAS.item_ids == [f"soas_{i:02d}" for i in range(1, 11)]
    assert (SOAS.scale.min, SOAS.scale.max, SOAS.scale.step) == (1, 7, 1)
    assert SOAS.scale.values == (1, 2, 3, 4, 5, 6, 7)
    n_rev = sum(SOAS.reverse_flags)
    assert 0 < n_rev < 10  # some, not all, negatively worded
    text = " ".join(it.text.lower() for it in SOAS.items)
    assert "stylus" in text and "target" in text and "force" in text
    for word in ("mode", "nash", "classic", "tau", "soft"):  # mode-blind
        assert word not in text


def test_builtin_tlx_definition():
    assert TLX.name == "tlx"
    assert TLX.item_ids == ["tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort", "tlx_frustration"]
    assert TLX.scale.values == tuple(range(0, 101, 5))
    assert not any(TLX.reverse_flags)
    perf = TLX.items[3]
    assert TLX.anchors(perf) == {0: "Perfect", 100: "Failure"}
    assert TLX.anchors(TLX.items[0])[0] != "Perfect"


def test_default_protocol_list_gives_builtins():
    lp = load_protocol(REPO / "protocols" / "quick.yaml")
    qs = load_questionnaires(lp.protocol.questionnaires, base_dir=lp.path.parent)
    assert [q.name for q in qs] == ["soas", "tlx"]
    assert qs[0] == SOAS and qs[1] == TLX


# --------------------------------------------------------------------------- scoring


def test_score_soas_against_hand_computation():
    values = [7, 6, 5, 4, 3, 2, 1, 7, 6, 5]
    # reversed value = 1 + 7 - v for the negatively worded items
    expected = [8 - v if rev else v for v, rev in zip(values, SOAS.reverse_flags)]
    assert scored_values(SOAS, values) == expected
    assert score(SOAS, values) == pytest.approx(sum(expected) / 10)
    # all answers 7: forward items give 7, reversed ones 1
    n_rev = sum(SOAS.reverse_flags)
    assert score(SOAS, [7] * 10) == pytest.approx((7 * (10 - n_rev) + 1 * n_rev) / 10)
    # the neutral point is a fixed point of reversal
    assert score(SOAS, [4] * 10) == 4.0


def test_score_custom_reverse_item():
    q = custom()
    # m_b reversed on 1..5: 2 -> 1 + 5 - 2 = 4; (5 + 4 + 3) / 3
    assert score(q, [5, 2, 3]) == pytest.approx(4.0)


def test_score_tlx_is_unweighted_mean():
    values = [0, 100, 35, 80, 55, 5]
    assert score(TLX, values) == pytest.approx(sum(values) / 6)


@pytest.mark.parametrize("values", [[4] * 9, [4] * 11, [4] * 9 + [8], [4] * 9 + [True], [4] * 9 + [3.5]])
def test_score_refuses_bad_values(values):
    with pytest.raises(QuestionnaireError):
        score(SOAS, values)


# --------------------------------------------------------------------------- terminal, piped


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class TimedInput:
    """stdin whose readline returns the next line after advancing the clock by its delay; '' at the end (EOF)."""

    def __init__(self, lines, clock: Clock):
        self.lines = list(lines)
        self.clock = clock

    def readline(self) -> str:
        if not self.lines:
            return ""
        item = self.lines.pop(0)
        text, delay = item if isinstance(item, tuple) else (item, 0.0)
        self.clock.t += delay
        return text + "\n"


def run(q, lines, **kw):
    clock = Clock()
    out = io.StringIO()
    result = administer(q, stdin=TimedInput(lines, clock), stdout=out, clock=clock, **kw)
    return result, out.getvalue()


def test_piped_bad_answers_are_asked_again_with_reason():
    lines = ["", "abc", "0", "8", "3.5", "5"] + ["4"] * 9 + ["y"]
    result, out = run(SOAS, lines)
    assert result.values == [5] + [4] * 9
    assert "No answer given" in out
    assert "'abc' is not a number" in out
    assert "0 is out of range" in out and "8 is out of range" in out
    assert "3.5 is not a whole number" in out
    assert out.count("Question 1 of 10") == 1  # one prompt block, re-asked on the same item
    assert not result.scripted and result.complete
    assert result.score == pytest.approx(score(SOAS, result.values))
    assert result.item_ids == SOAS.item_ids and result.reverse_scored == SOAS.reverse_flags


def test_piped_tlx_step_and_anchors_shown():
    lines = ["42", "40", "101", "-5", "50", "50", "50", "50", "50", "y"]
    result, out = run(TLX, lines)
    assert result.values == [40, 50, 50, 50, 50, 50]
    assert "42 is not a step of 5" in out
    assert "101 is out of range" in out and "-5 is out of range" in out
    assert "0 = Perfect" in out and "100 = Failure" in out and "0 = Very low" in out
    assert "0-100 in steps of 5" in out
    assert result.score == pytest.approx(sum(result.values) / 6)


def test_back_goes_one_item_back():
    # answer 1, 2, 3; 'b' at item 4 -> item 3 again (answer 6); then items 4..10
    lines = ["b", "1", "2", "3", "b", "6"] + ["7"] * 7 + ["y"]
    result, out = run(SOAS, lines)
    assert result.values == [1, 2, 6] + [7] * 7
    assert "nothing to go back to" in out  # 'b' at the first item
    assert out.count("Question 3 of 10") == 2
    assert "(your previous answer: 3)" in out
    assert result.attrs["changes"] == 1


def test_change_at_confirmation():
    lines = ["10", "20", "30", "40", "50", "60",
             "x", "7", "4", "95", "y"]  # 'x' and '7' refused; item 4 changed to 95
    result, out = run(TLX, lines)
    assert result.values == [10, 20, 30, 95, 50, 60]
    assert out.count("Your answers") == 4  # first summary, again after 'x', after '7' and after the change
    assert "Please enter y or a question number from 1 to 6" in out
    assert result.score == pytest.approx((10 + 20 + 30 + 95 + 50 + 60) / 6)


def test_summary_lists_items_and_answers():
    _, out = run(TLX, ["10", "20", "30", "40", "50", "60", "y"])
    summary = out[out.index("Your answers"):]
    for item, value in zip(TLX.items, [10, 20, 30, 40, 50, 60]):
        row = next(line for line in summary.splitlines() if item.label in line)
        assert str(value) in row.split(item.label, 1)[1]


def test_back_at_confirmation_keeps_answer_when_b_again():
    lines = ["10", "20", "30", "40", "50", "60", "2", "b", "y"]
    result, _ = run(TLX, lines)
    assert result.values == [10, 20, 30, 40, 50, 60]
    assert result.attrs["changes"] == 0


def test_enter_keeps_a_previous_answer_and_its_time():
    """At "(your previous answer: 30)" Enter keeps 30 (and the response time of the prompt that gave
    it); at an item never answered an empty line is still refused."""
    # item 3 asked again at the summary: Enter; then b at the summary asks item 6 again: Enter
    lines = [("", 1.0), ("10", 2.0), ("20", 1.0), ("30", 3.0), ("40", 1.0), ("50", 1.0), ("60", 1.0),
             ("3", 0.5), ("", 7.0), ("b", 0.5), ("", 0.5), ("y", 1.0)]
    result, out = run(TLX, lines)
    assert result.values == [10, 20, 30, 40, 50, 60]
    assert out.count("(your previous answer: 30)") == 1 and "Enter keeps 30" in out
    assert result.response_times_s == pytest.approx([3.0, 1.0, 3.0, 1.0, 1.0, 1.0])
    assert result.attrs["changes"] == 0


def test_response_times_from_prompt_to_valid_answer():
    clock_lines = [("abc", 1.0), ("3", 2.0), ("4", 0.5), ("b", 1.5), ("5", 4.0), ("2", 0.25)]
    q = custom()
    result, _ = run(q, clock_lines + [("y", 9.0)])
    # item 1: 1.0 + 2.0 (invalid attempt counts); item 2 kept answer from its second prompt: 4.0;
    # item 3: 0.25.  The 'b' (1.5 s) ended item 2's first prompt without an answer that was kept.
    assert result.values == [3, 5, 2]
    assert result.response_times_s == pytest.approx([3.0, 4.0, 0.25])
    assert result.attrs["duration_s"] == pytest.approx(1 + 2 + 0.5 + 1.5 + 4 + 0.25 + 9)


def test_header_shown_and_output_mode_blind():
    _, out = run(SOAS, ["4"] * 10 + ["y"], header="Trial 2 of 3")
    assert out.startswith("Trial 2 of 3\n")
    for word in ("NASH", "CLASSIC", "NONE", "tau", "mode"):
        assert word not in out


@pytest.mark.parametrize("n_lines, where", [(0, 0), (3, 3), (10, 10)])
def test_eof_raises_session_interrupted(n_lines, where):
    with pytest.raises(SessionInterrupted) as info:
        run(SOAS, ["5"] * n_lines)
    exc = info.value
    assert isinstance(exc, QuestionnaireInterrupted) and exc.exit_code == 130
    assert "soas" in str(exc) and "end of input" in str(exc)
    assert exc.item_index == where
    assert exc.answers == {i: 5 for i in SOAS.item_ids[:n_lines]}


def test_ctrl_c_raises_session_interrupted():
    class Interrupting:
        def __init__(self):
            self.n = 0

        def readline(self):
            self.n += 1
            if self.n == 3:
                raise KeyboardInterrupt
            return "50\n"

    with pytest.raises(QuestionnaireInterrupted, match="Ctrl-C") as info:
        administer(TLX, stdin=Interrupting(), stdout=io.StringIO())
    assert info.value.item_index == 2


# --------------------------------------------------------------------------- scripted answers


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


SOAS_V = [1, 2, 3, 4, 5, 6, 7, 1, 2, 3]
TLX_V = [10, 20, 30, 40, 50, 60]


def test_answers_same_for_every_trial(tmp_path):
    p = write(tmp_path, "a.yaml", f"soas: {SOAS_V}\ntlx: {TLX_V}\n")
    ans = ScriptedAnswers.load(p, [SOAS, TLX])
    assert not ans.keyed
    for trial in (1, 2, 17):
        res = ans.for_trial(trial)
        assert list(res) == ["soas", "tlx"]
        assert res["soas"].values == SOAS_V and res["tlx"].values == TLX_V
        assert res["soas"].scripted and res["tlx"].scripted
        assert all(math.isnan(t) for t in res["soas"].response_times_s)
        assert res["soas"].score == pytest.approx(
            sum(8 - v if r else v for v, r in zip(SOAS_V, SOAS.reverse_flags)) / 10)
        assert res["tlx"].score == pytest.approx(35.0)


def test_answers_keyed_by_trial_with_fallback(tmp_path):
    p = write(tmp_path, "a.yaml", f"""\
        tlx: {TLX_V}
        trials:
          1: {{soas: {SOAS_V}}}
          2: {{soas: {[7] * 10}, tlx: {[100] * 6}}}
        """)
    ans = ScriptedAnswers.load(p, [SOAS, TLX])
    assert ans.keyed
    assert ans.for_trial(1)["tlx"].values == TLX_V  # fallback to the top level
    assert ans.for_trial(2)["tlx"].values == [100] * 6
    assert ans.for_trial(2)["soas"].values == [7] * 10
    with pytest.raises(AnswersError, match="trial 3"):
        ans.for_trial(3)


@pytest.mark.parametrize("text, fragment", [
    (f"soas: {SOAS_V}\ntlx: [10, 20, 30, 42, 50, 60]\n",
     "answers.tlx[3] (tlx_performance): must be a multiple of 5 in 0..100, got 42 (line 2)"),
    (f"soas: {SOAS_V[:9]}\ntlx: {TLX_V}\n", "answers.soas: expected 10 values (soas_01..soas_10), got 9 (line 1)"),
    (f"soas: [8, 2, 3, 4, 5, 6, 7, 1, 2, 3]\ntlx: {TLX_V}\n", "answers.soas[0] (soas_01): must be a whole number in 1..7, got 8"),
    (f"soas: [1, 2, 3, 4, 5, 6, 7, 1, 2, 2.5]\ntlx: {TLX_V}\n", "answers.soas[9] (soas_10): must be a whole number in 1..7, got 2.5"),
    (f"soas: [1, 2, 3, 4, 5, 6, 7, 1, 2, yes]\ntlx: {TLX_V}\n", "answers.soas[9] (soas_10)"),
    (f"soas: {SOAS_V}\n", "no answers for tlx"),
    (f"soas: {SOAS_V}\ntlx: {TLX_V}\nnasa: [1]\n", "answers.nasa: unknown questionnaire (this protocol has soas, tlx) (line 3)"),
    (f"soas: {SOAS_V}\ntlx: {TLX_V}\n3: {{soas: {SOAS_V}}}\n", "answers.3: trial numbers go under 'trials:'"),
    (f"trials:\n  0: {{soas: {SOAS_V}, tlx: {TLX_V}}}\n", "answers.trials.0: trial numbers must be whole numbers >= 1"),
    (f"trials:\n  1: {{soas: {SOAS_V}}}\n", "answers.trials.1: no answers for tlx"),
    (f"trials:\n  1: {{soas: {SOAS_V}, tlx: {TLX_V}}}\n  2: {{soas: {SOAS_V}, tlx: [5, 5]}}\n",
     "answers.trials.2.tlx: expected 6 values"),
    ("trials: []\n", "answers.trials: must be a non-empty mapping"),
    ("soas: 5\ntlx: 5\n", "answers.soas: must be a list of 10 values"),
    ("", "empty answers file"),
    ("- 1\n- 2\n", "must be a YAML mapping"),
    ("soas: [1, 2\n", "YAML syntax error"),
])
def test_answers_invalid_files(tmp_path, text, fragment):
    p = write(tmp_path, "bad.yaml", text)
    with pytest.raises(AnswersError) as info:
        ScriptedAnswers.load(p, [SOAS, TLX])
    msg = str(info.value)
    assert fragment in msg and "\n" not in msg
    assert msg.startswith(str(p))
    assert info.value.exit_code == 2


def test_answers_missing_file(tmp_path):
    with pytest.raises(AnswersError, match="no such answers file"):
        ScriptedAnswers.load(tmp_path / "none.yaml", [SOAS, TLX])


def test_answers_follow_extended_items(tmp_path):
    q = custom()
    ans = ScriptedAnswers.load(write(tmp_path, "a.yaml", "mini: [1, 1, 1]\n"), [q])
    assert ans.for_trial(1)["mini"].score == pytest.approx((1 + 5 + 1) / 3)
    with pytest.raises(AnswersError, match="expected 3 values"):
        ScriptedAnswers.load(write(tmp_path, "b.yaml", "mini: [1, 1]\n"), [q])


# --------------------------------------------------------------------------- protocol replacement / extension


def protocol_with(tmp_path: Path, questionnaires_yaml: str) -> Path:
    text = (REPO / "protocols" / "quick.yaml").read_text()
    head, _, tail = text.partition("questionnaires:")
    tail = tail[tail.index("\npopulation"):]
    p = tmp_path / "study.yaml"
    p.write_text(head + "questionnaires:\n" + textwrap.indent(textwrap.dedent(questionnaires_yaml), "  ") + tail)
    return p


REPLACEMENT = textwrap.dedent("""\
    name: soas
    title: Agency (short)
    instructions: Answer quickly.
    scale:
      min: 1
      max: 5
      anchors: {1: Not at all, 3: Somewhat, 5: Completely}
    items:
      - {id: ag_1, text: I steered the stylus.}
      - {id: ag_2, text: The stylus was pushed around by the device., reverse: true, low: Never, high: All the time}
    """)


def test_protocol_replaces_builtin_items(tmp_path):
    (tmp_path / "items").mkdir()
    write(tmp_path / "items", "agency.yaml", REPLACEMENT)
    p = protocol_with(tmp_path, "- {name: soas, file: items/agency.yaml}\n- {name: tlx}\n")
    lp = load_protocol(p)
    soas, tlx = load_questionnaires(lp.protocol.questionnaires, base_dir=p.parent)
    assert soas.item_ids == ["ag_1", "ag_2"] and soas.scale.values == (1, 2, 3, 4, 5)
    assert soas.anchors(soas.items[1]) == {1: "Never", 3: "Somewhat", 5: "All the time"}
    assert tlx == TLX
    assert score(soas, [5, 2]) == pytest.approx((5 + (1 + 5 - 2)) / 2)
    result, out = run(soas, ["6", "5", "2", "y"])
    assert "6 is out of range" in out and result.values == [5, 2]


def test_protocol_extends_builtin_items(tmp_path):
    write(tmp_path, "more.yaml", """\
        name: tlx
        items:
          - {id: tlx_discomfort, label: Discomfort, text: "Discomfort: How uncomfortable was the stylus to hold?"}
        """)
    write(tmp_path, "soas_more.yaml", """\
        items:
          - {id: soas_11, text: The device resisted my movements., reverse: true}
        """)
    p = protocol_with(tmp_path, "- {name: soas, extra_items_file: soas_more.yaml}\n- {name: tlx, extra_items_file: more.yaml}\n")
    lp = load_protocol(p)
    soas, tlx = load_questionnaires(lp.protocol.questionnaires, base_dir=p.parent)
    assert soas.item_ids == SOAS.item_ids + ["soas_11"]
    assert tlx.item_ids == TLX.item_ids + ["tlx_discomfort"] and tlx.scale == TLX.scale
    values = [4] * 10 + [7]
    assert score(soas, values) == pytest.approx((sum(scored_values(SOAS, [4] * 10)) + 1) / 11)
    assert score(tlx, [50] * 6 + [100]) == pytest.approx((300 + 100) / 7)
    ans = ScriptedAnswers.load(write(tmp_path, "a.yaml", f"soas: {[4] * 11}\ntlx: {[50] * 7}\n"), [soas, tlx])
    assert ans.for_trial(1)["tlx"].item_ids[-1] == "tlx_discomfort"


@pytest.mark.parametrize("files, refs, fragments", [
    ({"q.yaml": REPLACEMENT.replace("reverse: true", "reverse: maybe")}, [{"name": "soas", "file": "q.yaml"}],
     ["q.yaml: items[1].reverse: ", "got maybe", "(line 10)"]),
    ({"q.yaml": REPLACEMENT.replace("instructions:", "colour: red\ninstructions:")}, [{"name": "soas", "file": "q.yaml"}],
     ["q.yaml: colour: unknown key", "(line 3)"]),
    ({"q.yaml": REPLACEMENT.replace("id: ag_2", "id: ag_1")}, [{"name": "soas", "file": "q.yaml"}],
     ["q.yaml: items[1].id: duplicate item id 'ag_1' (line 10)"]),
    ({"q.yaml": REPLACEMENT.replace("max: 5", "max: 6")}, [{"name": "soas", "file": "q.yaml"}],
     ["q.yaml: scale", "must label min and max, missing 6", "(line"]),
    ({"q.yaml": REPLACEMENT.replace("min: 1", "min: 1\n  step: 3")}, [{"name": "soas", "file": "q.yaml"}],
     ["q.yaml: scale", "max - min must be a multiple of step", "(line"]),
    ({"q.yaml": REPLACEMENT.replace("Not at all", "No")}, [{"name": "soas", "file": "q.yaml"}],
     ["q.yaml: scale.anchors", "got false", "(line 7)"]),  # YAML's No is a boolean
    ({"q.yaml": REPLACEMENT}, [{"name": "tlx", "file": "q.yaml"}],
     ["q.yaml: name: must be 'tlx' (the protocol's questionnaire), got 'soas' (line 1)"]),
    ({"q.yaml": "name: soas\ntitle: [unclosed\n"}, [{"name": "soas", "file": "q.yaml"}], ["q.yaml: YAML syntax error"]),
    ({}, [{"name": "soas", "file": "missing.yaml"}], ["missing.yaml: no such questionnaire file"]),
    ({}, ["nasa"], ["questionnaires[0].name: unknown questionnaire 'nasa'"]),
    ({"x.yaml": "items:\n  - {id: soas_03, text: Again}\n"}, [{"name": "soas", "extra_items_file": "x.yaml"}],
     ["x.yaml: items[0].id: duplicate item id 'soas_03' (line 2)"]),
    ({"x.yaml": "name: tlx\nitems:\n  - {id: soas_11, text: New}\n"}, [{"name": "soas", "extra_items_file": "x.yaml"}],
     ["x.yaml: name: these items extend 'soas', got 'tlx' (line 1)"]),
    ({"x.yaml": "items: []\n"}, [{"name": "soas", "extra_items_file": "x.yaml"}], ["x.yaml: items", "(line 1)"]),
])
def test_item_file_errors_name_file_field_line(tmp_path, files, refs, fragments):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(QuestionnaireError) as info:
        load_questionnaires(refs, base_dir=tmp_path)
    msg = str(info.value)
    assert "\n" not in msg
    for fragment in fragments:
        assert fragment in msg
    assert isinstance(info.value, InputError) and isinstance(info.value, ProtocolError) and info.value.exit_code == 2


# --------------------------------------------------------------------------- end to end under a pseudo-terminal

CHILD = r"""
import fcntl, json, math, os, sys, termios
fcntl.ioctl(0, termios.TIOCSCTTY, 0)  # the pty becomes the controlling terminal: Ctrl-C sends SIGINT
assert os.isatty(0) and os.isatty(1)
from softnash_study.errors import SessionInterrupted
from softnash_study.questionnaires import administer, builtin_questionnaire
try:
    r = administer(builtin_questionnaire("tlx"), stdin=sys.stdin, stdout=sys.stdout, header="Trial 1 of 1")
except SessionInterrupted as exc:
    print("INTERRUPTED:", exc, flush=True)
    sys.exit(exc.exit_code)
print("RESULT:" + json.dumps({"values": r.values, "times": r.response_times_s, "score": r.score,
                               "scripted": r.scripted}), flush=True)
"""


def test_end_to_end_under_pty(pty_spawn):
    child = pty_spawn([sys.executable, "-c", CHILD])
    try:
        child.expect(b"Question 1 of 6")
        child.expect(b"Your answer")
        child.send(b"42\n")  # not a step of 5
        child.expect(b"42 is not a step of 5")
        child.expect(b"Your answer")
        child.send(b"40\n")
        for answer in (b"50", b"60", b"b", b"65", b"5", b"70", b"80"):
            child.expect(b"Your answer")
            child.send(answer + b"\n")
        child.expect(b"Enter y to accept")
        child.send(b"6\n")
        child.expect(b"Question 6 of 6")
        child.expect(b"Your answer")
        child.send(b"85\n")
        child.expect(b"Enter y to accept")
        child.send(b"y\n")
        code = child.finish()
        rest = child.buffer
    finally:
        child.kill()
    assert code == 0, rest
    line = next(ln for ln in rest.decode().splitlines() if ln.startswith("RESULT:"))
    result = json.loads(line[len("RESULT:"):])
    assert result["values"] == [40, 50, 65, 5, 70, 85]
    assert result["score"] == pytest.approx((40 + 50 + 65 + 5 + 70 + 85) / 6)
    assert result["scripted"] is False
    assert all(t > 0 and math.isfinite(t) for t in result["times"])


@pytest.mark.parametrize("key, reason", [(b"\x03", "Ctrl-C"), (b"\x04", "end of input")])
def test_interrupt_under_pty(key, reason, pty_spawn):
    child = pty_spawn([sys.executable, "-c", CHILD])
    try:
        child.expect(b"Your answer")
        child.send(b"50\n")
        child.expect(b"Question 2 of 6")
        child.expect(b"Your answer")
        child.send(key)
        code = child.finish()
        rest = child.buffer
    finally:
        child.kill()
    assert code == 130
    assert f"interrupted ({reason}) at question 2 of 6".encode() in rest


def test_docs_list_builtin_items():
    doc = (REPO / "docs" / "questionnaires.md").read_text()
    for q in (SOAS, TLX):
        for item in q.items:
            row = next((ln for ln in doc.splitlines() if ln.startswith(f"| `{item.id}` |")), None)
            assert row is not None, item.id
            assert item.text in row and (("| yes |" in row) == item.reverse)
