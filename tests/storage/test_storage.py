"""Per-participant HDF5 storage: round trip, commit rules, resume state, damaged files."""

from __future__ import annotations

import hashlib
import math
import shutil
import threading
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np
import pytest

from softnash_study import __version__, storage
from softnash_study.config.protocol import load_protocol
from softnash_study.errors import InputError, StorageError
from softnash_study.records import (
    SAMPLE_FIELDS,
    SCHEMA_VERSION,
    SIM_FIELDS,
    QuestionnaireResult,
    TrialRecord,
)
from softnash_study.storage import Event

ROOT = Path(__file__).resolve().parents[2]
T0 = "2025-03-04T10:00:00.000+01:00"
T1 = "2025-03-04T10:00:05.000+01:00"


@pytest.fixture(scope="module")
def lp():
    return load_protocol(ROOT / "protocols" / "quick.yaml")


@pytest.fixture()
def schedule(lp):
    modes = lp.protocol.mode_names
    return [(modes[i % len(modes)], 1000 + 7 * i) for i in range(6)]


def make_samples(seed: int, n: int, dtype=np.float64, sim: bool = False) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    fields = {**SAMPLE_FIELDS, **(SIM_FIELDS if sim else {})}
    out = {}
    for name, (trailing, _, _) in fields.items():
        if name == "flags":
            out[name] = rng.integers(0, 32, size=n).astype(np.uint8)
        elif name in ("time", "timestamps"):
            out[name] = (np.arange(n) / 1000.0).astype(dtype)
        else:
            out[name] = rng.standard_normal((n,) + trailing).astype(dtype)
    return out


def make_record(lp, schedule, index: int, *, complete: bool = True, n: int = 300, dtype=np.float64,
                sim: bool = False, attrs=None) -> TrialRecord:
    mode, seed = schedule[index - 1]
    m = lp.protocol.mode(mode)
    return TrialRecord(trial_index=index, mode=mode, kind=m.kind, tau=float("nan") if m.tau is None else m.tau,
                       seed=seed, complete=complete, started=T0, ended=T1 if complete else "",
                       sample_rate_hz=1000.0, samples=make_samples(seed + (0 if complete else 1), n, dtype, sim),
                       attrs=dict(attrs or {"period_p50_us": 1000.2, "late_count": 3}))


def make_q(name: str, *, complete: bool = True, values=None) -> QuestionnaireResult:
    n = 10 if name == "soas" else 6
    vals = list(values) if values is not None else [(i % 7) + 1 if name == "soas" else 5 * i for i in range(n)]
    rev = [i % 3 == 0 for i in range(n)] if name == "soas" else []
    return QuestionnaireResult(name=name, item_ids=[f"{name}_{i + 1}" for i in range(n)], values=vals,
                               response_times_s=[1.5 + 0.1 * i for i in range(len(vals))],
                               score=float(np.mean(vals)) if vals else float("nan"), scripted=True,
                               complete=complete, reverse_scored=rev)


def create(path, lp, schedule, **kw):
    args = dict(participant="P01", loaded_protocol=lp, schedule_trials=schedule,
                schedule_meta={"design": "williams", "sequence": 2, "schedule_file": "schedules/quick.yaml"},
                simulated=True, device={"backend": "sim", "model": "simulator", "serial": ""})
    args.update(kw)
    storage.create_participant_file(path, **args)


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


QS = ["soas", "tlx"]


# --------------------------------------------------------------------------- round trip


def test_round_trip_values_dtypes_units(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    r1 = make_record(lp, schedule, 1, dtype=np.float32, sim=True)
    r2 = make_record(lp, schedule, 2, dtype=np.float64, attrs={"abort_reason": None, "note": "ok",
                                                               "periods_us": [999.0, 1001.5], "ok": True})
    storage.commit_trial(p, r1, questionnaires={"soas": make_q("soas"), "tlx": make_q("tlx")})
    storage.commit_trial(p, r2)
    assert storage.verify_file(p) == []

    data = storage.read_participant(p)
    assert data.participant == "P01" and data.simulated is True
    assert data.protocol_text == lp.text and data.protocol_sha256 == lp.sha256
    assert data.software_version == __version__
    assert data.attrs["schema_version"] == SCHEMA_VERSION and data.attrs["study"] == lp.protocol.study.name
    assert datetime.fromisoformat(data.attrs["created"]).tzinfo is not None
    assert data.schedule == schedule
    assert data.schedule_meta == {"design": "williams", "sequence": 2, "schedule_file": "schedules/quick.yaml"}
    assert data.device == {"backend": "sim", "model": "simulator", "serial": ""}
    assert [t.trial_index for t in data.trials] == [1, 2]

    for rec, stored in ((r1, data.trials[0]), (r2, data.trials[1])):
        assert stored.key == rec.key and stored.mode == rec.mode and stored.kind == rec.kind
        assert stored.seed == rec.seed and stored.complete is True
        assert (math.isnan(stored.tau) and math.isnan(rec.tau)) or stored.tau == rec.tau
        assert stored.n_samples == rec.n_samples
        samples = stored.load_samples()
        assert set(samples) == set(rec.samples)
        for name, arr in rec.samples.items():
            assert samples[name].dtype == arr.dtype, name
            np.testing.assert_array_equal(samples[name], arr)
        for k, v in rec.attrs.items():
            if v is not None:
                assert stored.attrs[k] == v
        assert "abort_reason" not in stored.attrs  # None attributes are left out
        back = stored.to_record()
        assert back.started == T0 and back.ended == T1 and back.sample_rate_hz == 1000.0

    q = data.trials[0].questionnaires
    assert set(q) == {"soas", "tlx"}
    assert q["soas"] == make_q("soas") and q["tlx"].values == make_q("tlx").values
    assert q["tlx"].reverse_scored == [False] * 6  # stored as all-false when not given
    assert data.trials[1].questionnaires == {}

    # every dataset: unit and description; sample datasets chunked, compressed (gzip default), checksummed
    with h5py.File(p, "r") as f:
        seen = []

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                seen.append(name)
                assert "unit" in obj.attrs and "description" in obj.attrs, name

        f.visititems(visit)
        assert len(seen) > 2 * len(SAMPLE_FIELDS)
        for key in (r1.key, r2.key):
            g = f["trials"][key]
            for name, (_, unit, desc) in SAMPLE_FIELDS.items():
                d = g[name]
                assert d.attrs["unit"] == unit and d.attrs["description"] == desc
                assert d.chunks is not None and d.fletcher32 and d.compression == "gzip"
        assert f["trials"][r1.key]["human_force"].attrs["unit"] == SIM_FIELDS["human_force"][1]


def test_lzf_and_uncompressed_and_empty_trial(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule, compression="lzf")
    storage.commit_trial(p, make_record(lp, schedule, 1))  # auto: the file's lzf
    storage.commit_trial(p, make_record(lp, schedule, 2), compression=None)
    empty = make_record(lp, schedule, 3, complete=False, n=0)
    storage.commit_trial(p, empty)
    with h5py.File(p, "r") as f:
        assert f["trials/01_" + schedule[0][0]]["position"].compression == "lzf"
        d = f["trials/02_" + schedule[1][0]]["position"]
        assert d.compression is None and d.fletcher32
    assert storage.verify_file(p) == []
    t3 = storage.read_participant(p).trial(3)
    assert t3.n_samples == 0 and t3.load_samples(["position"])["position"].shape == (0, 3)


def test_write_participant_matches_commits(tmp_path, lp, schedule):
    recs = [make_record(lp, schedule, i, dtype=np.float32, sim=True) for i in (1, 2, 3)]
    qs = {"soas": make_q("soas"), "tlx": make_q("tlx")}
    a, b = tmp_path / "A.h5", tmp_path / "B.h5"
    storage.write_participant(a, participant="A", loaded_protocol=lp, schedule_trials=schedule, schedule_meta={},
                              simulated=True, device={}, trials=[(r, qs) for r in recs],
                              events=[Event(T0, "note", None, "simulated")])
    create(b, lp, schedule, participant="B")
    for r in recs:
        storage.commit_trial(b, r, questionnaires=qs)
    assert storage.verify_file(a) == [] and storage.verify_file(b) == []
    da, db = storage.read_participant(a), storage.read_participant(b)
    assert da.events == [Event(T0, "note", None, "simulated")]
    assert len(da.trials) == len(db.trials) == 3
    for ta, tb in zip(da.trials, db.trials):
        assert ta.questionnaires == tb.questionnaires
        sa, sb = ta.load_samples(), tb.load_samples()
        for name in sa:
            assert sa[name].dtype == sb[name].dtype
            np.testing.assert_array_equal(sa[name], sb[name])
    with pytest.raises(InputError, match="already exists"):
        storage.write_participant(a, participant="A", loaded_protocol=lp, schedule_trials=schedule,
                                  schedule_meta={}, simulated=True, device={}, trials=[])
    storage.write_participant(a, participant="A", loaded_protocol=lp, schedule_trials=schedule, schedule_meta={},
                              simulated=True, device={}, trials=[], overwrite=True)
    assert storage.read_participant(a).trials == []


# --------------------------------------------------------------------------- commit rules


def test_refuses_to_overwrite(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    storage.commit_trial(p, make_record(lp, schedule, 1))
    before = sha(p)
    with pytest.raises(InputError, match="P01.h5.*already exists"):
        create(p, lp, schedule)
    assert sha(p) == before


def test_complete_trial_never_stored_twice(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    storage.commit_trial(p, make_record(lp, schedule, 1))
    before = sha(p)
    for rec in (make_record(lp, schedule, 1), make_record(lp, schedule, 1, complete=False)):
        with pytest.raises(StorageError, match="never stored twice"):
            storage.commit_trial(p, rec)
    assert sha(p) == before
    assert not storage.tmp_path(p).exists() and not storage.lock_path(p).exists()


def test_incomplete_attempt_moved_to_aborted(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    first = make_record(lp, schedule, 2, complete=False, n=120)
    second = make_record(lp, schedule, 2, complete=False, n=80)
    storage.commit_trial(p, first)
    st = storage.session_state(p, questionnaire_names=QS)
    assert st.incomplete_attempts == {2: 1} and st.next_trial.index == 1
    storage.commit_trial(p, second)
    final = make_record(lp, schedule, 2)
    storage.commit_trial(p, final, questionnaires={q: make_q(q) for q in QS})
    data = storage.read_participant(p)
    assert [t.key for t in data.aborted] == [f"{first.key}_a1", f"{first.key}_a2"]
    for stored, rec in zip(data.aborted, (first, second)):
        assert stored.complete is False and stored.attrs["moved_reason"].startswith("incomplete")
        np.testing.assert_array_equal(stored.load_samples(["position"])["position"], rec.samples["position"])
    assert data.trial(2).complete
    np.testing.assert_array_equal(data.trial(2).load_samples(["force"])["force"], final.samples["force"])
    assert storage.session_state(p, questionnaire_names=QS).incomplete_attempts == {2: 2}
    assert storage.verify_file(p) == []


def test_drop_previous_attempt_frees_space(tmp_path, lp, schedule):
    keep, drop = tmp_path / "K.h5", tmp_path / "D.h5"
    attempt = make_record(lp, schedule, 1, complete=False, n=20000)
    for p in (keep, drop):
        create(p, lp, schedule, compression=None)
        storage.commit_trial(p, attempt)
    storage.commit_trial(keep, make_record(lp, schedule, 1, n=100), keep_previous_attempt=True)
    storage.commit_trial(drop, make_record(lp, schedule, 1, n=100), keep_previous_attempt=False)
    d = storage.read_participant(drop)
    assert d.aborted == [] and d.trial(1).complete and d.trial(1).n_samples == 100
    assert len(storage.read_participant(keep).aborted) == 1
    # the dropped attempt's (uncompressed) bytes are really gone from the file
    dropped = sum(a.nbytes for a in attempt.samples.values())
    assert drop.stat().st_size < keep.stat().st_size - 0.95 * dropped
    assert storage.verify_file(drop) == []


def test_questionnaires_committed_later(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule[:2])
    storage.commit_trial(p, make_record(lp, schedule, 1), questionnaires={"soas": make_q("soas")})
    st = storage.session_state(p, questionnaire_names=QS)
    assert st.missing_questionnaires == {1: ["tlx"]} and st.next_trial.index == 2
    key = make_record(lp, schedule, 1).key
    partial = make_q("tlx", complete=False, values=[10, 20])
    storage.commit_questionnaires(p, key, {"tlx": partial})
    assert storage.session_state(p, questionnaire_names=QS).missing_questionnaires == {1: ["tlx"]}
    assert storage.read_participant(p).trial(1).questionnaires["tlx"].values == [10, 20]
    storage.commit_questionnaires(p, key, {"tlx": make_q("tlx")})  # replaces the incomplete one
    assert storage.session_state(p, questionnaire_names=QS).missing_questionnaires == {}
    before = sha(p)
    with pytest.raises(StorageError, match="tlx.*never stored twice"):
        storage.commit_questionnaires(p, key, {"tlx": make_q("tlx")})
    with pytest.raises(InputError, match="no trial 02_"):
        storage.commit_questionnaires(p, make_record(lp, schedule, 2).key, {"tlx": make_q("tlx")})
    assert sha(p) == before
    storage.commit_trial(p, make_record(lp, schedule, 2), questionnaires={q: make_q(q) for q in QS})
    assert storage.session_state(p, questionnaire_names=QS).finished


def test_record_must_match_schedule_and_fields(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    before = sha(p)
    rec = make_record(lp, schedule, 1)
    rec.seed += 1
    with pytest.raises(InputError, match="planned as .* with seed 1000"):
        storage.commit_trial(p, rec)
    rec = make_record(lp, schedule, 1)
    rec.trial_index = len(schedule) + 1
    with pytest.raises(InputError, match="outside the schedule"):
        storage.commit_trial(p, rec)
    rec = make_record(lp, schedule, 1)
    del rec.samples["force"]
    with pytest.raises(InputError, match="lacks force"):
        storage.commit_trial(p, rec)
    rec = make_record(lp, schedule, 1)
    rec.samples["position"] = rec.samples["position"][:, :2]
    with pytest.raises(InputError, match=r"position.*expected shape \(N, 3\)"):
        storage.commit_trial(p, rec)
    rec = make_record(lp, schedule, 1)
    rec.samples["velocity"] = rec.samples["velocity"][:-1]
    with pytest.raises(InputError, match="velocity.*samples"):
        storage.commit_trial(p, rec)
    rec = make_record(lp, schedule, 1)
    rec.samples["bogus"] = rec.samples["time"]
    with pytest.raises(InputError, match="unknown field 'bogus'"):
        storage.commit_trial(p, rec)
    rec = make_record(lp, schedule, 1, attrs={"complete": False})
    with pytest.raises(InputError, match="reserved"):
        storage.commit_trial(p, rec)
    with pytest.raises(InputError, match="compression"):
        storage.commit_trial(p, make_record(lp, schedule, 1), compression="zstd")
    with pytest.raises(InputError, match="10 values for 6 items|values for"):
        storage.commit_trial(p, make_record(lp, schedule, 1),
                             questionnaires={"tlx": make_q("tlx", values=list(range(10)))})
    assert sha(p) == before
    with pytest.raises(InputError, match="participant"):
        create(tmp_path / "x.h5", lp, schedule, participant="P 01/..")
    with pytest.raises(InputError, match="not a mode of the protocol"):
        create(tmp_path / "y.h5", lp, [("NOPE", 1)])
    with pytest.raises(InputError, match="does not exist"):
        create(tmp_path / "no" / "z.h5", lp, schedule)
    with pytest.raises(InputError, match="no such participant file"):
        storage.commit_trial(tmp_path / "missing.h5", make_record(lp, schedule, 1))


# --------------------------------------------------------------------------- events and resume


def test_events_and_resume_state(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule[:4])
    st = storage.session_state(p, questionnaire_names=QS)
    assert [t.index for t in st.planned] == [1, 2, 3, 4] and st.complete == []
    assert st.next_trial == storage.PlannedTrial(1, *schedule[0]) and not st.finished
    all_q = {q: make_q(q) for q in QS}
    storage.commit_trial(p, make_record(lp, schedule, 1), questionnaires=all_q)
    storage.append_events(p, [Event(T1, "skip", 2, "participant asked for a break"),
                              Event(T1, "note", None, "café ☕ noted")])
    st = storage.session_state(p, questionnaire_names=QS)
    assert st.skipped == [2] and st.next_trial.index == 3
    storage.commit_trial(p, make_record(lp, schedule, 3), questionnaires=all_q)
    storage.commit_trial(p, make_record(lp, schedule, 4), questionnaires=all_q)
    st = storage.session_state(p, questionnaire_names=QS)
    assert st.next_trial is None and st.finished and st.complete == [1, 3, 4]
    # repeat the last trial: retired to /aborted, due again
    name = storage.retire_trial(p, 4, reason="participant distracted", time=T1)
    assert name == make_record(lp, schedule, 4).key + "_a1"
    st = storage.session_state(p, questionnaire_names=QS)
    assert st.next_trial.index == 4 and st.repeats == {4: 1} and not st.finished
    # a repeat event after a skip makes the skipped trial due again
    storage.append_events(p, [Event(T1, "repeat", 2, "run it after all")])
    st = storage.session_state(p, questionnaire_names=QS)
    assert st.skipped == [] and st.next_trial.index == 2
    events = storage.read_participant(p).events
    assert [e.kind for e in events] == ["skip", "note", "repeat", "repeat"]
    assert events[1] == Event(T1, "note", None, "café ☕ noted")
    with pytest.raises(InputError, match="kind"):
        storage.append_events(p, [Event(T1, "party", None, "")])
    with pytest.raises(InputError, match="timezone"):
        storage.append_events(p, [Event("2025-03-04T10:00:00", "note", None, "")])
    assert storage.verify_file(p) == []


def test_stale_tmp_is_ignored_and_removed(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    storage.tmp_path(p).write_bytes(b"half a commit from a crash")
    assert storage.read_participant(p).trials == []
    storage.commit_trial(p, make_record(lp, schedule, 1))
    assert not storage.tmp_path(p).exists()
    assert storage.read_participant(p).trial(1).complete


def test_lock_refuses_a_second_writer(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    held, release, errors = threading.Event(), threading.Event(), []

    def holder():
        with storage.participant_lock(p):
            with storage.participant_lock(p):  # re-entrant in the same thread
                held.set()
                release.wait(10)

    t = threading.Thread(target=holder)
    t.start()
    assert held.wait(10)
    try:
        with storage.participant_lock(p, timeout_s=0.0):
            errors.append("acquired")
    except StorageError as exc:
        errors.append(str(exc))
    release.set()
    t.join()
    assert len(errors) == 1 and "another process is writing" in errors[0] and "P01.h5" in errors[0]
    with storage.participant_lock(p):
        pass
    assert not storage.lock_path(p).exists()


def test_load_samples_subset_and_unknown(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule)
    rec = make_record(lp, schedule, 1)
    storage.commit_trial(p, rec)
    t = storage.read_participant(p).trial(1)
    got = t.load_samples(["time", "flags"])
    assert set(got) == {"time", "flags"} and got["flags"].dtype == np.uint8
    with pytest.raises(InputError, match="no sample field 'nope'"):
        t.load_samples(["nope"])


# --------------------------------------------------------------------------- damaged and foreign files


@pytest.fixture()
def good_file(tmp_path, lp, schedule):
    p = tmp_path / "P01.h5"
    create(p, lp, schedule, compression=None)
    storage.commit_trial(p, make_record(lp, schedule, 1, n=5000))
    return p


def test_truncated_file(good_file, lp, schedule):
    bad = good_file.with_name("T.h5")
    data = good_file.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(StorageError, match="T.h5"):
        storage.read_participant(bad)
    problems = storage.verify_file(bad)
    assert problems and all("T.h5" in x for x in problems)
    with pytest.raises(StorageError, match="T.h5"):
        storage.commit_trial(bad, make_record(lp, schedule, 2))
    assert bad.read_bytes() == data[: len(data) // 2]


def test_random_bytes_and_foreign_hdf5(tmp_path):
    rnd = tmp_path / "R.h5"
    rnd.write_bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(StorageError, match=r"R\.h5: not a softnash participant file \(not an HDF5 file\)"):
        storage.read_participant(rnd)
    foreign = tmp_path / "F.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(StorageError, match=r"F\.h5: not a softnash participant file"):
        storage.read_participant(foreign)
    with pytest.raises(StorageError, match=r"F\.h5: not a softnash"):
        storage.session_state(foreign, questionnaire_names=QS)
    assert storage.verify_file(foreign) and storage.verify_file(rnd)
    with pytest.raises(StorageError, match="M.h5: no such"):
        storage.read_participant(tmp_path / "M.h5")


def test_flipped_bytes_caught_by_checksum(good_file, lp, schedule):
    key = make_record(lp, schedule, 1).key
    with h5py.File(good_file, "r") as f:
        info = f[f"trials/{key}/position"].id.get_chunk_info(0)
    raw = bytearray(good_file.read_bytes())
    raw[info.byte_offset + 100] ^= 0xFF
    good_file.write_bytes(bytes(raw))
    problems = storage.verify_file(good_file)
    assert any(f"/trials/{key}/position" in x for x in problems), problems
    with pytest.raises(StorageError, match="P01.h5: damaged"):
        storage.read_participant(good_file).trial(1).load_samples(["position"])


def test_missing_required_names_and_newer_schema(good_file, lp, schedule):
    key = make_record(lp, schedule, 1).key
    a = good_file.with_name("A.h5")
    shutil.copyfile(good_file, a)
    with h5py.File(a, "r+") as f:
        del f[f"trials/{key}/force"]
    with pytest.raises(StorageError, match=f"A.h5: damaged: /trials/{key} lacks dataset force"):
        storage.read_participant(a)
    b = good_file.with_name("B.h5")
    shutil.copyfile(good_file, b)
    with h5py.File(b, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(StorageError, match="B.h5: written with schema_version"):
        storage.read_participant(b)
    c = good_file.with_name("C.h5")
    shutil.copyfile(good_file, c)
    with h5py.File(c, "r+") as f:
        del f.attrs["protocol_sha256"]
    assert any("protocol_sha256" in x for x in storage.verify_file(c))
