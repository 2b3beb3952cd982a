"""Counterbalanced schedules: designs, schedule files, matching and the ``softnash schedule`` command.

Balance is counted here with plain loops over the orders, independently of the
library's own ``balance_counts``.
"""

from __future__ import annotations

import functools
import itertools
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import LoadedProtocol, load_protocol, parse_protocol
from softnash_study.errors import InputError, ScheduleError
from softnash_study.config.schedule import (
    SEED_LIMIT,
    Schedule,
    check_schedule_matches,
    distinct_seeds,
    find_default_schedule,
    latin_design,
    load_schedule,
    make_schedule,
    parse_schedule,
    participant_row,
    pilot_schedule,
    schedule_to_yaml,
    williams_design,
    write_schedule,
)

ROOT = Path(__file__).resolve().parents[2]
OMEGA6 = ROOT / "protocols" / "softnash-omega6.yaml"
QUICK = ROOT / "protocols" / "quick.yaml"
SHIPPED = ROOT / "schedules" / "softnash-omega6-n12.yaml"


@functools.lru_cache(maxsize=None)
def omega6() -> LoadedProtocol:
    return load_protocol(OMEGA6)


@functools.lru_cache(maxsize=None)
def quick() -> LoadedProtocol:
    return load_protocol(QUICK)


@functools.lru_cache(maxsize=None)
def protocol_with(n_modes: int, study_seed: int = 7) -> LoadedProtocol:
    """quick.yaml with ``n_modes`` modes (a mix of kinds) and the given study seed."""
    data = yaml.safe_load(QUICK.read_text())
    kinds = [{"kind": "classic"}, {"kind": "none"}]
    modes = []
    for i in range(n_modes):
        mode = {"name": f"NASH_{i}", "kind": "softnash", "tau": float(i)}
        if i < len(kinds):
            mode = {"name": ["CLASSIC", "NONE"][i], **kinds[i]}
        modes.append(mode)
    data["modes"] = modes
    data["study"]["seed"] = study_seed
    text = yaml.safe_dump(data)
    return LoadedProtocol(parse_protocol(text), text=text, path=None)


def is_permutation(order, symbols) -> bool:
    return sorted(order) == sorted(symbols) and len(set(order)) == len(order)


def position_counts(orders) -> Counter:
    c: Counter = Counter()
    for row in orders:
        for pos, sym in enumerate(row):
            c[(sym, pos)] += 1
    return c


def pair_counts(orders) -> Counter:
    c: Counter = Counter()
    for row in orders:
        for i in range(len(row) - 1):
            c[(row[i], row[i + 1])] += 1
    return c


# --------------------------------------------------------------------------- designs


@pytest.mark.parametrize("n", range(1, 13))
def test_williams_design_is_balanced(n):
    rows = williams_design(n)
    assert len(rows) == (2 * n if n % 2 and n > 1 else n)
    assert all(is_permutation(r, range(n)) for r in rows)
    # each half of an odd design (and the whole even one) is a Latin square
    for block in (rows[:n], rows[n:] or rows[:n]):
        pos = position_counts(block)
        assert all(pos[(s, j)] == 1 for s in range(n) for j in range(n))
    pairs = pair_counts(rows)
    per_pair = 2 if n % 2 else 1
    for a, b in itertools.permutations(range(n), 2):
        assert pairs[(a, b)] == per_pair, (a, b)
    assert sum(pairs.values()) == len(rows) * (n - 1)  # no self-pairs


@pytest.mark.parametrize("n", range(1, 9))
def test_latin_design_is_a_latin_square(n):
    rows = latin_design(n)
    assert len(rows) == n
    for j in range(n):
        assert sorted(r[j] for r in rows) == list(range(n))
    assert all(is_permutation(r, range(n)) for r in rows)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "4"])
def test_design_size_must_be_a_positive_integer(bad):
    with pytest.raises(InputError, match="number of modes"):
        williams_design(bad)


# --------------------------------------------------------------------------- schedules (properties)


@settings(max_examples=120, deadline=None)
@given(
    n_modes=st.integers(2, 10),
    participants=st.integers(1, 45),
    seed=st.integers(0, 2**40),
    design=st.sampled_from(["williams", "latin", "random"]),
)
def test_schedule_properties(n_modes, participants, seed, design):
    lp = protocol_with(n_modes)
    modes = lp.protocol.mode_names
    s = make_schedule(lp, participants=participants, seed=seed, design=design)

    assert s.modes == modes and s.design == design and s.seed == seed
    assert s.protocol_sha256 == lp.sha256
    width = max(2, len(str(participants)))
    assert [p.id for p in s.participants] == [f"P{k:0{width}d}" for k in range(1, participants + 1)]
    orders = [[t.mode for t in p.trials] for p in s.participants]
    assert all(is_permutation(o, modes) for o in orders)

    seeds = [t.seed for p in s.participants for t in p.trials]
    assert len(seeds) == participants * n_modes
    assert len(set(seeds)) == len(seeds)
    assert all(0 <= x < 2**31 for x in seeds)

    if design == "random":
        assert s.sequences == participants
        return
    n_seq = (2 * n_modes if n_modes % 2 else n_modes) if design == "williams" else n_modes
    assert s.sequences == n_seq
    full_blocks = participants // n_seq
    for b in range(full_blocks):
        block = orders[b * n_seq:(b + 1) * n_seq]
        block_rows = s.participants[b * n_seq:(b + 1) * n_seq]
        assert sorted(p.sequence for p in block_rows) == list(range(1, n_seq + 1))
        pos = position_counts(block)
        assert {pos[(m, j)] for m in modes for j in range(n_modes)} == {n_seq // n_modes}
        if design == "williams":
            pairs = pair_counts(block)
            assert {pairs[(a, c)] for a, c in itertools.permutations(modes, 2)} == {n_seq // n_modes}
    # participants with the same sequence number have the same order
    by_seq: dict = {}
    for p, o in zip(s.participants, orders):
        assert by_seq.setdefault(p.sequence, o) == o
    if design == "williams":
        assert (s.balance_notes == []) == (participants % n_seq == 0)
    # the file round-trips
    assert parse_schedule(schedule_to_yaml(s)) == s


@settings(max_examples=25, deadline=None)
@given(n_modes=st.integers(2, 10), participants=st.integers(1, 30), seed=st.integers(0, 2**31))
def test_same_inputs_give_byte_identical_yaml(n_modes, participants, seed):
    lp = protocol_with(n_modes)
    a = schedule_to_yaml(make_schedule(lp, participants=participants, seed=seed))
    b = schedule_to_yaml(make_schedule(protocol_with(n_modes), participants=participants, seed=seed))
    assert a == b
    assert a != schedule_to_yaml(make_schedule(lp, participants=participants, seed=seed + 1))


def test_seed_defaults_to_study_seed_and_draws_labels_and_rows():
    lp7, lp8 = protocol_with(6, 7), protocol_with(6, 8)
    assert make_schedule(lp7, participants=6).seed == 7
    assert make_schedule(lp7, participants=6) == make_schedule(lp7, participants=6, seed=7)
    assert make_schedule(lp8, participants=6).seed == 8
    # the first participant's order and sequence vary with the seed (labels and row order are drawn)
    firsts = {tuple(make_schedule(lp7, participants=1, seed=s).participants[0].modes) for s in range(20)}
    seqs = {make_schedule(lp7, participants=1, seed=s).participants[0].sequence for s in range(20)}
    assert len(firsts) > 10 and len(seqs) > 1


def test_larger_schedule_extends_smaller_one():
    s12 = make_schedule(omega6(), participants=12)
    s16 = make_schedule(omega6(), participants=16)
    assert s16.participants[:12] == s12.participants


def test_distinct_seeds_skips_repeats():
    class Repeating:
        """generate_state words 0,0,2,2,4,4,... -> seeds 0,0,1,1,2,2,..."""

        def generate_state(self, m, dtype=None):
            return (np.arange(m, dtype=np.uint32) // 2) * 2

    out = distinct_seeds(Repeating(), 10)
    assert out == list(range(10))
    assert distinct_seeds(Repeating(), 4) == out[:4]


@pytest.mark.parametrize(
    "kwargs, field",
    [({"participants": 0}, "participants"), ({"participants": -1}, "participants"), ({"participants": 2.0}, "participants"),
     ({"participants": 3, "seed": -1}, "seed"), ({"participants": 3, "design": "balanced"}, "design")],
)
def test_make_schedule_rejects_bad_input(kwargs, field):
    with pytest.raises(InputError, match=f"^{field}:"):
        make_schedule(quick(), **kwargs)


# --------------------------------------------------------------------------- the omega6 cases


def test_omega6_16_participants_two_complete_williams_blocks():
    s = make_schedule(omega6(), participants=16, seed=7)
    assert s.sequences == 8 and s.balance_notes == []
    orders = [p.modes for p in s.participants]
    for block in (orders[:8], orders[8:]):
        pos = position_counts(block)
        assert set(pos.values()) == {1} and len(pos) == 64
        pairs = pair_counts(block)
        assert set(pairs.values()) == {1} and len(pairs) == 56
    assert orders[:8] == orders[8:]


def test_omega6_12_participants_explains_what_stays_unbalanced():
    s = make_schedule(omega6(), participants=12)
    text = " ".join(s.balance_notes)
    assert "12 participants with 8 williams sequences" in text
    assert "4 sequences" in text and "8 or 16" in text
    # the stated extra sequences are those of P09..P12
    extra = sorted(p.sequence for p in s.participants[8:])
    assert "(" + ", ".join(map(str, extra)) + ")" in text
    # carryover statement: the 4 extra rows repeat 4*7 = 28 ordered pairs
    pairs = pair_counts([p.modes for p in s.participants])
    twice = sum(1 for v in pairs.values() if v == 2)
    assert twice == 28 and f"{twice} adjacent 2 times" in text


def test_latin_and_random_designs_say_what_they_do_not_balance():
    latin = make_schedule(quick(), participants=6, design="latin")
    assert any(n.startswith("carryover unbalanced") for n in latin.balance_notes)
    assert not any(n.startswith("positions") for n in latin.balance_notes)
    rnd = make_schedule(quick(), participants=6, design="random")
    assert rnd.balance_notes[0].startswith("random design")


# --------------------------------------------------------------------------- files


def test_write_refuses_overwrite_and_force_replaces(tmp_path):
    path = tmp_path / "sub" / "s.yaml"
    s = make_schedule(quick(), participants=3)
    write_schedule(s, path)
    before = path.read_bytes()
    with pytest.raises(ScheduleError, match="already exists"):
        write_schedule(make_schedule(quick(), participants=4), path)
    assert path.read_bytes() == before
    write_schedule(make_schedule(quick(), participants=4), path, force=True)
    assert len(load_schedule(path).participants) == 4
    assert sorted(p.name for p in path.parent.iterdir()) == ["s.yaml"]  # no temporary files left
    with pytest.raises(ScheduleError, match="directory"):
        write_schedule(s, tmp_path, force=True)


def test_load_round_trip_and_source(tmp_path):
    s = make_schedule(omega6(), participants=5, design="random")
    path = write_schedule(s, tmp_path / "r.yaml")
    loaded = load_schedule(path)
    assert loaded == s and loaded.source == path


def _valid_doc() -> dict:
    return yaml.safe_load(schedule_to_yaml(make_schedule(quick(), participants=3)))


def _mutations():
    def drop(key):
        return lambda d: d.pop(key)

    def setp(i, key, value):
        return lambda d: d["participants"][i].__setitem__(key, value)

    def sett(i, j, key, value):
        return lambda d: d["participants"][i]["trials"][j].__setitem__(key, value)

    return [
        ("missing design", drop("design"), r"\(root\): required key 'design'"),
        ("missing participants", drop("participants"), "participants"),
        ("bad hash", lambda d: d.__setitem__("protocol_sha256", "abc"), "protocol_sha256: must be 64"),
        ("seed type", lambda d: d.__setitem__("seed", "seven"), "seed: must be an integer"),
        ("bad design", lambda d: d.__setitem__("design", "greco"), "design: must be one of"),
        ("modes not list", lambda d: d.__setitem__("modes", "CLASSIC"), "modes: must be a list"),
        ("duplicate mode", lambda d: d.__setitem__("modes", ["CLASSIC", "CLASSIC", "NONE"]), "modes: mode names must be unique"),
        ("unknown key", lambda d: d.__setitem__("seeds", 3), "seeds: unknown key"),
        ("participants empty", lambda d: d.__setitem__("participants", []), "participants: must not be empty"),
        ("duplicate id", setp(2, "id", "P01"), r"participants\[2\]\.id: P01 appears more than once"),
        ("id type", setp(0, "id", 1), r"participants\[0\]\.id: must be a non-empty string"),
        ("id with a path", setp(0, "id", "../P01"), r"participants\[0\]\.id: IDs may contain only letters, digits"),
        ("id too long", setp(1, "id", "P" * 65), r"participants\[1\]\.id: IDs may contain only .*\(1-64 characters\)"),
        ("sequence type", setp(1, "sequence", "x"), r"participants\[1\]\.sequence"),
        ("missing trials", lambda d: d["participants"][0].pop("trials"), r"participants\[0\]: required key 'trials'"),
        ("unknown mode", sett(0, 1, "mode", "NASH_9"), r"participants\[0\]\.trials\[1\]\.mode: NASH_9 is not one"),
        ("repeated mode", lambda d: d["participants"][1]["trials"][0].__setitem__("mode", d["participants"][1]["trials"][1]["mode"]),
         r"participants\[1\]\.trials: the order of P02 is not a permutation"),
        ("short order", lambda d: d["participants"][1]["trials"].pop(), r"participants\[1\]\.trials: .*missing"),
        ("seed range", sett(0, 0, "seed", 2**31), r"participants\[0\]\.trials\[0\]\.seed: must be <"),
        ("negative seed", sett(0, 0, "seed", -5), r"participants\[0\]\.trials\[0\]\.seed: must be >= 0"),
        ("repeated seed", lambda d: d["participants"][2]["trials"][1].__setitem__("seed", d["participants"][0]["trials"][0]["seed"]),
         r"participants\[2\]\.trials\[1\]\.seed: .* repeats participants\[0\]\.trials\[0\]\.seed"),
        ("top-level list", lambda d: None, None),
    ]


@pytest.mark.parametrize("name, mutate, pattern", _mutations(), ids=[m[0] for m in _mutations()])
def test_malformed_schedule_gets_one_line_naming_the_field(tmp_path, name, mutate, pattern):
    doc = _valid_doc()
    mutate(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc if pattern else [doc], sort_keys=False))
    with pytest.raises(ScheduleError) as exc:
        load_schedule(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(path))
    assert "(line " in msg
    if pattern:
        assert re.search(pattern, msg), msg
    else:
        assert "must be a mapping" in msg


@pytest.mark.parametrize(
    "content, pattern",
    [(b"", "empty schedule file"), (b"\x00\x01\x02binary", "binary"), (b"study: [unclosed", "YAML syntax error"),
     (b"\xff\xfe\xfa", "not UTF-8")],
)
def test_unusable_schedule_files(tmp_path, content, pattern):
    path = tmp_path / "x.yaml"
    path.write_bytes(content)
    with pytest.raises(ScheduleError, match=pattern):
        load_schedule(path)


def test_missing_and_directory_schedule_files(tmp_path):
    with pytest.raises(ScheduleError, match="no such schedule file"):
        load_schedule(tmp_path / "nope.yaml")
    with pytest.raises(ScheduleError, match="is a directory"):
        load_schedule(tmp_path)


# --------------------------------------------------------------------------- matching


def test_mismatched_protocol_is_refused_with_what_differs():
    s = make_schedule(quick(), participants=3)
    with pytest.raises(ScheduleError) as exc:
        check_schedule_matches(s, omega6())
    msg = str(exc.value)
    assert quick().sha256[:12] in msg and omega6().sha256[:12] in msg
    assert "modes missing from the schedule: NASH_0, NASH_1, NASH_3, NASH_5, NASH_8" in msg
    assert "modes not in the protocol" not in msg
    with pytest.raises(ScheduleError, match="modes not in the protocol: NASH_0"):
        check_schedule_matches(make_schedule(omega6(), participants=2), quick())


def test_changed_protocol_with_same_modes_is_refused_by_hash():
    s = make_schedule(protocol_with(4, 7), participants=4)
    check_schedule_matches(s, protocol_with(4, 7))
    with pytest.raises(ScheduleError) as exc:
        check_schedule_matches(s, protocol_with(4, 8))
    msg = str(exc.value)
    assert protocol_with(4, 7).sha256[:12] in msg and protocol_with(4, 8).sha256[:12] in msg
    assert "missing" not in msg


def test_find_default_schedule(tmp_path):
    assert find_default_schedule(quick(), tmp_path / "absent") is None
    (tmp_path / "garbage.yaml").write_bytes(b"\x00\x01")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "broken.yml").write_text("a: [\n")
    write_schedule(make_schedule(omega6(), participants=2), tmp_path / "omega.yaml")
    assert find_default_schedule(quick(), tmp_path) is None
    mine = write_schedule(make_schedule(quick(), participants=3), tmp_path / "quick.yaml")
    assert find_default_schedule(quick(), tmp_path) == mine
    write_schedule(make_schedule(quick(), participants=6), tmp_path / "quick6.yml")
    with pytest.raises(ScheduleError, match="2 schedules .*quick.yaml, .*quick6.yml"):
        find_default_schedule(quick(), tmp_path)


def test_find_default_schedule_refuses_a_broken_match(tmp_path):
    doc = _valid_doc()
    doc["participants"][0]["trials"].pop()
    (tmp_path / "q.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(ScheduleError, match="not a permutation"):
        find_default_schedule(quick(), tmp_path)


def test_participant_row():
    s = make_schedule(quick(), participants=3)
    assert participant_row(s, "P02") is s.participants[1]
    assert participant_row(s, "P04") is None


def test_pilot_schedule():
    lp = omega6()
    a = pilot_schedule(lp, "PILOT1")
    assert is_permutation(a.modes, lp.protocol.mode_names)
    assert len(set(a.seeds)) == len(a.seeds) and all(0 <= x < SEED_LIMIT for x in a.seeds)
    assert a == pilot_schedule(lp, "PILOT1") and a.sequence == 0 and a.id == "PILOT1"
    others = {tuple(pilot_schedule(lp, f"X{i}").modes) for i in range(10)}
    assert len(others) > 5
    with pytest.raises(InputError, match="participant"):
        pilot_schedule(lp, "  ")
    for bad in ("P 01", "P01.h5", "a/b", "P" * 65):  # the ID names the participant's file: the one ID rule
        with pytest.raises(InputError, match=r"participant: IDs may contain only letters, digits, '-' and '_'"):
            pilot_schedule(lp, bad)


# --------------------------------------------------------------------------- shipped file


def test_shipped_schedule_matches_protocol():
    s = load_schedule(SHIPPED)
    check_schedule_matches(s, omega6())
    again = make_schedule(omega6(), participants=len(s.participants), seed=s.seed, design=s.design)
    assert again.participants == s.participants and again.balance_notes == s.balance_notes
    assert find_default_schedule(omega6(), SHIPPED.parent) == SHIPPED


# --------------------------------------------------------------------------- CLI

runner = CliRunner()


def test_cli_default_path_no_overwrite_and_force(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["schedule", str(QUICK), "--participants", "6"])
    assert r.exit_code == 0, r.output
    path = tmp_path / "schedules" / "softnash-quick-n6-s7.yaml"
    assert f"Wrote {Path('schedules') / path.name}" in r.stdout
    assert r.stderr == ""  # 6 participants = 1 complete block of 6 williams sequences for 3 modes
    before = path.read_bytes()

    r = runner.invoke(app, ["schedule", str(QUICK), "--participants", "6", "--seed", "7", "--design", "latin"])
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("Error:") and "already exists" in r.stderr
    assert path.read_bytes() == before

    r = runner.invoke(app, ["schedule", str(QUICK), "--participants", "6", "--design", "latin", "--force"])
    assert r.exit_code == 0 and load_schedule(path).design == "latin"


@pytest.mark.parametrize(
    "args, pattern",
    [(["--participants", "0"], "participants"), (["--participants", "-2"], "participants"),
     (["--participants", "3", "--design", "x"], "design"), (["--participants", "3", "--seed", "-1"], "seed")],
)
def test_cli_bad_options_exit_2_one_line(tmp_path, monkeypatch, args, pattern):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["schedule", str(QUICK), *args])
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"Error: {pattern}")
    assert not (tmp_path / "schedules").exists()


def test_cli_bad_protocol_exit_2(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("study: [\n")
    r = runner.invoke(app, ["schedule", str(bad), "--participants", "3", "--out", str(tmp_path / "s.yaml")])
    assert r.exit_code == 2 and r.stderr.startswith("Error:") and r.stderr.count("\n") == 1
    assert not (tmp_path / "s.yaml").exists()


def test_cli_omega6_16_is_two_blocks_reproducibly(tmp_path):
    outs = []
    for name in ("a.yaml", "b.yaml"):
        r = runner.invoke(app, ["schedule", str(OMEGA6), "--participants", "16", "--seed", "7", "--out", str(tmp_path / name)])
        assert r.exit_code == 0 and r.stderr == ""
        assert "2 complete blocks" in r.stdout
        outs.append((tmp_path / name).read_bytes())
    assert outs[0] == outs[1]
    s = load_schedule(tmp_path / "a.yaml")
    for block in (s.participants[:8], s.participants[8:]):
        assert sorted(p.sequence for p in block) == list(range(1, 9))
        assert set(pair_counts([p.modes for p in block]).values()) == {1}


def test_cli_omega6_12_explains_on_stderr(tmp_path):
    r = runner.invoke(app, ["schedule", str(OMEGA6), "--participants", "12", "--out", str(tmp_path / "s.yaml")])
    assert r.exit_code == 0
    assert "12 participants with 8 williams sequences" in r.stderr and "nearest balanced counts: 8 or 16" in r.stderr
    assert "12 participants" not in r.stdout.split("\n", 1)[0]
    assert isinstance(load_schedule(tmp_path / "s.yaml"), Schedule)
