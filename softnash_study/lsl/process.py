"""The LSL process: owns the outlets and the inlets, so the servo process never waits on the network.

The servo loop writes sample rows into a :class:`~softnash_study.lsl.ring.SampleRing`;
this process polls the ring every ``POLL_S`` and pushes what it finds to
``softnash-samples`` as one chunk with one time stamp per sample.  Markers and
requests come through a pipe (``("marker", json, t)``, ``("resolve", specs, timeout)``,
``("begin",)``, ``("collect", t0, t1)``, ``("sync",)``, ``("close",)``); every request
but a marker is answered on the same pipe.  The process exits when the pipe closes.
"""

from __future__ import annotations

import time

from softnash_study.lsl.recorder import InletBuffer, resolve
from softnash_study.lsl.ring import SampleRing
from softnash_study.lsl.streams import ROW_WIDTH, load_pylsl, markers_info, samples_info

POLL_S = 0.004
#: how long connected consumers get to receive the last samples and markers before the outlets go
LINGER_S = 0.5


class _Pusher:
    def __init__(self, pylsl, ring: SampleRing, outlet):
        self.ring, self.outlet = ring, outlet
        self.last = 0
        self.lost = 0
        self.pushed = 0

    def drain(self) -> None:
        while True:
            r = self.ring.read_new(self.last)
            self.last, self.lost = r.next_index, self.lost + r.lost
            if len(r.rows) == 0:
                return
            self.outlet.push_chunk(r.rows[:, 1:], timestamp=r.rows[:, 0].tolist())
            self.pushed += len(r.rows)

    def stats(self) -> dict:
        return {"rows_written": self.ring.written, "rows_pushed": self.pushed, "rows_lost": self.lost}


def lsl_main(ring_name: str, capacity: int, conn, options: dict) -> None:
    """Entry point of the spawned process."""
    try:
        pylsl = load_pylsl()
    except Exception as exc:  # the pylsl wheel ships liblsl; a broken install is reported, not raised
        conn.send(("error", f"pylsl could not be loaded: {exc}"))
        return
    ring = SampleRing(width=ROW_WIDTH, capacity=capacity, name=ring_name)
    sid = options["source_id"]
    outlet = pylsl.StreamOutlet(samples_info(pylsl, rate_hz=options["rate_hz"], source_id=sid + "-samples",
                                             study=options["study"], participant=options["participant"],
                                             blind=options["blind"]), 0, 360)
    markers = pylsl.StreamOutlet(markers_info(pylsl, source_id=sid + "-markers", study=options["study"],
                                              participant=options["participant"]))
    pusher = _Pusher(pylsl, ring, outlet)
    inlets: list[InletBuffer] = []
    conn.send(("ready", pylsl.library_version()))
    try:
        while True:
            pusher.drain()
            for b in inlets:
                b.pull()
            if not conn.poll(POLL_S):
                continue
            msg = conn.recv()
            kind = msg[0]
            if kind == "marker":
                markers.push_sample([msg[1]], msg[2])
            elif kind == "resolve":
                found, missing = resolve(pylsl, msg[1], timeout_s=msg[2])
                inlets.extend(InletBuffer(pylsl, info) for info in found)
                conn.send(("resolved", [b.name for b in inlets], missing))
            elif kind == "begin":
                for b in inlets:
                    b.clear()
                conn.send(("ok",))
            elif kind == "collect":
                pusher.drain()
                conn.send(("collected", [b.collect(msg[1], msg[2]) for b in inlets]))
            elif kind == "consumers":
                conn.send(("consumers", bool(markers.have_consumers())))
            elif kind == "sync":
                pusher.drain()
                conn.send(("synced", pusher.stats()))
            elif kind == "close":
                pusher.drain()
                if outlet.have_consumers() or markers.have_consumers():
                    time.sleep(LINGER_S)  # liblsl sends from its own threads; destroying an outlet drops what is queued
                conn.send(("closed", pusher.stats()))
                return
    except (EOFError, OSError, KeyboardInterrupt):  # the session went away
        return
    finally:
        ring.close()
