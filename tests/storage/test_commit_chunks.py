"""Chunks filtered ahead of a commit (issue 13 item 7, storage.chunks): what they must be.

The properties: a filtered chunk is byte for byte the chunk HDF5 itself stores for the same
data and filters (shuffle, deflate, fletcher32; the last chunk padded with zeros); a trial
committed from prepared chunks reads back exactly as its samples, through h5py and through
the HDF5 command-line tools, and is stored exactly as the same trial committed without
them; anything that does not fit (other filters, another array, a failed thread) leaves
the commit to write the samples itself.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from softnash_study import storage
from softnash_study.config.protocol import load_protocol
from softnash_study.records import SAMPLE_FIELDS, TrialRecord
from softnash_study.storage import chunks, write as write_mod
from softnash_study.storage.layout import _filters

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
T0 = "2026-01-05T10:00:00+00:00"
RNG = np.random.default_rng(13)
#: arrays covering the cases of the filters: element sizes 1, 2, 4, 8, both byte orders, bool,
#: all-0xFF bytes (the checksum's 65535-not-0 case), smooth and random data, a partial last chunk
ARRAYS = {
    "f64_rows": RNG.standard_normal((1001, 3)),
    "f32": RNG.standard_normal(777).astype(np.float32),
    "u8": RNG.integers(0, 256, 1003).astype(np.uint8),
    "ones": np.full(999, 255, np.uint8),
    "smooth": np.sin(np.arange(5000) / 100.0),
    "zeros": np.zeros(10),
    "big_endian": RNG.standard_normal(50).astype(">f8"),
    "bool": RNG.integers(0, 2, 33).astype(bool),
    "i16": RNG.integers(-5, 5, 71).astype(np.int16),
}
PIPELINES = [("gzip", 4), ("gzip", 1), ("gzip", 9), ("gzip", 0), (None, None)]


@pytest.mark.parametrize("compression,level", PIPELINES)
def test_a_filtered_chunk_is_the_chunk_hdf5_stores(tmp_path, compression, level):
    """Each chunk of a dataset written by h5py as usual, read raw (read_direct_chunk), equals
    filter_chunk of the same rows: shuffle, deflate and checksum as HDF5's, mask 0."""
    filters = _filters(compression, level)
    pipe = chunks.Pipeline.of(filters)
    with h5py.File(tmp_path / "ref.h5", "w") as f:
        for name, arr in ARRAYS.items():
            rows = 97 if arr.shape[0] > 100 else 7  # never a divisor: the last chunk is partial
            d = f.create_dataset(name, data=arr, chunks=(rows,) + arr.shape[1:], maxshape=(None,) + arr.shape[1:],
                                 **filters)
            for r0, block in chunks._chunk_blocks(arr, rows):
                mask, stored = d.id.read_direct_chunk((r0,) + (0,) * (arr.ndim - 1))
                assert mask == 0
                body, checksum = stored[:-4], stored[-4:]
                # each filter on its own (whatever zlib build HDF5 uses) ...
                assert chunks.fletcher32(body).to_bytes(4, "little") == checksum, (name, r0)
                raw = zlib.decompress(body) if level is not None else body
                plain = np.ascontiguousarray(block).tobytes()
                assert raw == (chunks.shuffle(plain, arr.dtype.itemsize) if pipe.shuffle else plain), (name, r0)
                # ... and the whole chunk (HDF5 and Python share the system zlib here)
                assert chunks.filter_chunk(block, pipe) == stored, (name, r0)


def test_shuffle_and_checksum_follow_their_definitions():
    """The shuffle's permutation and the checksum's sums, written out directly on small inputs."""
    raw = bytes(range(24)) + b"\x63"  # three 8-byte elements and one byte past them
    want = bytes(raw[i * 8 + j] for j in range(8) for i in range(3)) + b"\x63"
    assert chunks.shuffle(raw, 8) == want
    for data in (b"", b"\x01", b"\xff\xff", b"\xff\xff\x00\x01", bytes(range(255)) * 300, b"\xff" * 70001,
                 RNG.integers(0, 256, (1 << 21) + 3).astype(np.uint8).tobytes()):  # more than one block of 2**20 words
        words = [(data[k] << 8) | (data[k + 1] if k + 1 < len(data) else 0) for k in range(0, len(data), 2)]
        s1, s2 = 0, 0  # the C loop, reducing after every word (the same residues as every 360)
        for w in words:
            s1 = s1 + w
            s1 = (s1 & 0xFFFF) + (s1 >> 16)
            s2 = s2 + s1
            s2 = (s2 & 0xFFFF) + (s2 >> 16)
        s1 = (s1 & 0xFFFF) + (s1 >> 16)
        s2 = (s2 & 0xFFFF) + (s2 >> 16)
        assert chunks.fletcher32(data) == (s2 << 16) | s1, data[:8]


# --------------------------------------------------------------------------- commits


def make_file(path: Path, compression="gzip", n_trials: int = 4):
    lp = load_protocol(QUICK)
    modes = lp.protocol.mode_names
    plan = [(modes[i % len(modes)], 300 + i) for i in range(n_trials)]
    storage.create_participant_file(path, participant=path.stem, loaded_protocol=lp, schedule_trials=plan,
                                    schedule_meta={"design": "test"}, simulated=True, device={"backend": "sim"},
                                    compression=compression)
    return plan


def record(i: int, mode: str, seed: int, *, n: int = 3001, samples=None) -> TrialRecord:
    rng = np.random.default_rng(seed)
    if samples is None:
        samples = {name: (rng.integers(0, 32, n).astype(np.uint8) if name == "flags"
                          else (rng.standard_normal((n,) + trailing) * 1e-2).astype(np.float32 if i % 2 else np.float64))
                   for name, (trailing, _, _) in SAMPLE_FIELDS.items()}
    kind = "classic" if mode == "CLASSIC" else "none" if mode == "NONE" else "softnash"
    return TrialRecord(trial_index=i, mode=mode, kind=kind, tau=1.0 if kind == "softnash" else math.nan, seed=seed,
                       complete=True, started=T0, ended=T0, sample_rate_hz=1000.0, samples=samples)


@pytest.fixture
def direct_writes(monkeypatch):
    """The names of the datasets a commit stored from prepared chunks."""
    seen: list[str] = []
    real = write_mod.write_chunks

    def spy(d, ready):
        seen.append(d.name.rsplit("/", 1)[1])
        real(d, ready)

    monkeypatch.setattr(write_mod, "write_chunks", spy)
    return seen


def test_a_prepared_commit_reads_back_exactly_and_is_stored_as_an_ordinary_one(tmp_path, direct_writes):
    path = tmp_path / "P01.h5"
    plan = make_file(path)
    first = record(1, *plan[0], n=40001)  # several chunks a dataset, the last one partial
    prepared = storage.prepare_commit(path, first)
    storage.commit_trial(path, first, prepared=prepared)
    assert sorted(direct_writes) == sorted(SAMPLE_FIELDS)  # every sample dataset came from the prepared chunks
    # the same samples as trial 2, committed without prepared chunks (h5py filters them itself)
    second = record(2, *plan[1], samples=first.samples)
    storage.commit_trial(path, second)
    assert storage.verify_file(path) == []
    data = storage.read_participant(path)
    got = data.trial(1).load_samples()
    for name, arr in first.samples.items():
        assert got[name].dtype == arr.dtype and got[name].tobytes() == arr.tobytes(), name
    with h5py.File(path, "r") as f:
        for name in SAMPLE_FIELDS:
            a, b = f[f"trials/{first.key}/{name}"], f[f"trials/{second.key}/{name}"]
            pa, pb = a.id.get_create_plist(), b.id.get_create_plist()
            assert [pa.get_filter(k)[:3] for k in range(pa.get_nfilters())] == \
                   [pb.get_filter(k)[:3] for k in range(pb.get_nfilters())] == [(2, 1, (a.dtype.itemsize,)),
                                                                               (1, 1, (4,)), (3, 0, ())]
            assert (a.shape, a.chunks, a.maxshape, a.dtype) == (b.shape, b.chunks, b.maxshape, b.dtype)
            assert a.id.get_num_chunks() == b.id.get_num_chunks() == -(-a.shape[0] // a.chunks[0])
            for k in range(a.id.get_num_chunks()):
                ca, cb = a.id.get_chunk_info(k), b.id.get_chunk_info(k)
                assert ca.chunk_offset == cb.chunk_offset
                assert a.id.read_direct_chunk(ca.chunk_offset) == b.id.read_direct_chunk(cb.chunk_offset)


@pytest.mark.skipif(shutil.which("h5dump") is None, reason="h5dump (hdf5-tools) is not installed")
def test_h5dump_decodes_a_prepared_commit_to_the_samples(tmp_path, direct_writes):
    """The HDF5 tools (another HDF5 build) decode the datasets: checksum verified, bytes equal."""
    path = tmp_path / "P02.h5"
    plan = make_file(path)
    rec = record(1, *plan[0])
    storage.commit_trial(path, rec, prepared=storage.prepare_commit(path, rec))
    assert "position" in direct_writes
    for name in ("position", "flags", "time"):
        out = tmp_path / f"{name}.bin"
        res = subprocess.run(["h5dump", "-d", f"/trials/{rec.key}/{name}", "-b", "LE", "-o", str(out), str(path)],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        assert out.read_bytes() == rec.samples[name].astype(rec.samples[name].dtype.newbyteorder("<")).tobytes()


def test_chunks_that_do_not_fit_are_not_used(tmp_path, direct_writes, monkeypatch):
    """Other filters than prepared for, another array, a filter thread that failed: the commit
    writes the samples itself, and they read back exactly."""
    path = tmp_path / "P03.h5"
    plan = make_file(path)
    recs = [record(i, *plan[i - 1]) for i in (1, 2, 3)]
    # 1: prepared for gzip, committed uncompressed
    storage.commit_trial(path, recs[0], prepared=storage.prepare_commit(path, recs[0]), compression=None)
    # 2: prepared for a copy of the samples, not the committed arrays
    copy = record(2, *plan[1], samples={k: v.copy() for k, v in recs[1].samples.items()})
    storage.commit_trial(path, recs[1], prepared=storage.prepare_commit(path, copy))
    # 3: one chunk's filtering fails in its thread
    real = chunks.filter_chunk
    calls = [0]

    def flaky(block, pipe):
        calls[0] += 1
        if calls[0] == 3:
            raise MemoryError("no memory for this chunk")
        return real(block, pipe)

    monkeypatch.setattr(chunks, "filter_chunk", flaky)
    prepared = storage.prepare_commit(path, recs[2])
    storage.commit_trial(path, recs[2], prepared=prepared)
    assert calls[0] > 3
    assert len(direct_writes) == len(SAMPLE_FIELDS) - 1  # all of trial 3 but the dataset whose chunk failed
    assert storage.verify_file(path) == []
    data = storage.read_participant(path)
    for rec in recs:
        got = data.trial(rec.trial_index).load_samples()
        assert all(got[k].tobytes() == v.tobytes() for k, v in rec.samples.items())
    with h5py.File(path, "r") as f:
        assert f[f"trials/{recs[0].key}/position"].compression is None


def test_lzf_no_compression_and_a_bad_record_prepare_nothing(tmp_path):
    path = tmp_path / "P04.h5"
    plan = make_file(path, compression="lzf")
    rec = record(1, *plan[0])
    assert storage.prepare_commit(path, rec) is None  # lzf: the commit filters the samples itself
    storage.commit_trial(path, rec, prepared=None)
    make_file(tmp_path / "P06.h5", compression=None)
    assert storage.prepare_commit(tmp_path / "P06.h5", rec) is None  # only a checksum: HDF5 does it faster
    bad = record(2, *plan[1])
    bad.samples.pop("position")
    assert storage.prepare_commit(tmp_path / "P04.h5", bad) is None
    assert storage.prepare_commit(tmp_path / "absent.h5", rec) is None


def test_a_prepared_practice_trial_reads_back_exactly(tmp_path, direct_writes):
    lp = load_protocol(QUICK)
    path = tmp_path / "P05.h5"
    storage.create_participant_file(path, participant="P05", loaded_protocol=lp, schedule_trials=[("NONE", 1)],
                                    schedule_meta={}, simulated=True, device={"backend": "sim"},
                                    practice_plan=[("NONE", 7, 2.0)])
    rec = record(1, "NONE", 7, n=2000)
    storage.commit_practice(path, rec, prepared=storage.prepare_commit(path, rec))
    assert sorted(direct_writes) == sorted(SAMPLE_FIELDS)
    assert storage.verify_file(path) == []
    with h5py.File(path, "r") as f:
        g = f[f"practice/{rec.key}"]
        assert all(g[k][()].tobytes() == v.tobytes() for k, v in rec.samples.items())
