"""A minimal XDF 1.0 recorder for the tests: what LabRecorder does, for numeric and string streams.

Format (https://github.com/sccn/xdf/wiki/Specifications): ``XDF:`` then chunks
``[NumLengthBytes][Length][Tag uint16][Content]``; tags 1 FileHeader, 2 StreamHeader,
3 Samples, 4 ClockOffset, 6 StreamFooter.  Every sample here carries its time stamp.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_FMT = {"float32": "<f4", "double64": "<f8", "int32": "<i4", "int16": "<i2", "int8": "<i1", "int64": "<i8"}


def _varlen(n: int) -> bytes:
    if n < 256:
        return b"\x01" + struct.pack("<B", n)
    if n < 2**32:
        return b"\x04" + struct.pack("<I", n)
    return b"\x08" + struct.pack("<Q", n)


def _chunk(tag: int, content: bytes) -> bytes:
    return _varlen(len(content) + 2) + struct.pack("<H", tag) + content


def write_xdf(path: Path, streams: list[dict]) -> Path:
    """``streams``: dicts with ``xml`` (StreamInfo.as_xml()), ``format``, ``data`` (n, c), ``stamps`` (n,),
    ``offsets`` ((k, 2): collection time, offset)."""
    out = bytearray(b"XDF:")
    out += _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    for sid, s in enumerate(streams, start=1):
        out += _chunk(2, struct.pack("<I", sid) + s["xml"].encode())
    for sid, s in enumerate(streams, start=1):
        data, stamps = s["data"], np.asarray(s["stamps"], dtype=np.float64)
        body = bytearray(struct.pack("<I", sid) + _varlen(len(stamps)))
        for k in range(len(stamps)):
            body += b"\x08" + struct.pack("<d", stamps[k])
            if s["format"] == "string":
                for v in data[k]:
                    raw = str(v).encode()
                    body += _varlen(len(raw)) + raw
            else:
                body += np.asarray(data[k], dtype=_FMT[s["format"]]).tobytes()
        out += _chunk(3, bytes(body))
        for t, o in s.get("offsets", []):
            out += _chunk(4, struct.pack("<I", sid) + struct.pack("<dd", t, o))
        footer = (f"<?xml version=\"1.0\"?><info><first_timestamp>{stamps[0] if len(stamps) else 0}</first_timestamp>"
                  f"<last_timestamp>{stamps[-1] if len(stamps) else 0}</last_timestamp>"
                  f"<sample_count>{len(stamps)}</sample_count></info>")
        out += _chunk(6, struct.pack("<I", sid) + footer.encode())
    Path(path).write_bytes(bytes(out))
    return Path(path)
