"""The ``mouse`` backend: pilot a protocol by hand with the mouse in the participant window.

Position, in the device frame (x toward the participant, y right, z up, m):

* ``y, z``: the viewing ray through the pointer pixel ``(u, v)`` meets the box's
  mid-depth plane ``x = x_c``: ``r(s) = e + s d``, ``d = R^T [(u - c_x)/f, (v - c_y)/f, 1]``,
  ``s = (x_c - e_x) / d_x`` (:func:`~softnash_study.display.projection.unproject_to_plane_x`),
  so a cursor at mid depth sits exactly under the pointer;
* ``x``: the depth command of the display window: the wheel (2 mm per notch, forward =
  away from the participant) and W/Up (away), S/Down (toward) at 40 mm/s while held;
  Home or R recentres it;

all clamped to the workspace box.  Before the first pointer event the stylus rests at
the box centre.

Velocity: the pointer arrives at the display's frame rate, so a finite difference over
successive pointer samples ``v_raw = (p_k - p_j) / (t_k - t_j)`` (event times, at least
5 ms apart; ``v_raw = 0`` once the pointer has been still for 100 ms) is low-passed at
every read, ``v <- v + (1 - exp(-dt / tau)) (v_raw - v)`` with ``tau = velocity_tau_s``.

Forces are computed and recorded by the servo loop but not felt: ``send_force`` keeps
the last one in :attr:`MouseDevice.last_force`, and :meth:`info` reports
``simulated=True``, ``model="mouse"``, ``extra={"forces_rendered": False}`` so the
data are marked as such.

Windows: pass the session's ``display`` (a :class:`~softnash_study.display.DisplayClient`)
so the pointer is read from the window that shows the target.  Without one the device
opens its own window (cursor only).  Under ``SDL_VIDEODRIVER=dummy`` without a display
it opens no window at all: the pointer block is then fed with
:meth:`MouseDevice.inject_pointer` (device contract tests, headless pilots).
"""

from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np

from softnash_study.devices.base import Device, DeviceInfo, force_bound
from softnash_study.devices.factory import BACKENDS
from softnash_study.errors import DeviceError, InputError

#: the workspace used when neither a display nor a workspace is given (protocols/softnash-omega6.yaml's box)
DEFAULT_WORKSPACE_MIN = (-0.05, -0.06, -0.045)
DEFAULT_WORKSPACE_MAX = (0.05, 0.06, 0.045)
#: the window size assumed by the headless (injected) pointer when none is given
HEADLESS_SIZE = (1024, 768)
MIN_DIFF_DT_S = 0.005
STILL_AFTER_S = 0.1


class MouseDevice(Device):
    """Stylus position from the mouse pointer and wheel/keys; forces recorded, not felt.

    Parameters
    ----------
    max_force_N
        Last-line force bound (as for every backend); the backend's own limit is the Omega.6's.
    display
        The session's participant window; ``None``: open one (or none when headless).
    workspace_min, workspace_max
        The box the pointer maps into (default: the display's, else the Omega.6 protocol's).
    velocity_tau_s
        Time constant of the velocity low-pass, s.
    """

    backend = "mouse"

    @classmethod
    def from_protocol(cls, protocol=None, *, participant=None, display=None, max_force_N=None,
                      opening=None) -> "MouseDevice":
        """The pointer in ``display`` (the session's participant window) drives the cursor inside the
        protocol's ``safety.workspace`` box."""
        ws = protocol.safety.workspace if protocol is not None else None
        return cls(max_force_N=force_bound(protocol, max_force_N), display=display,
                   workspace_min=None if ws is None else ws.min_m, workspace_max=None if ws is None else ws.max_m)

    def __init__(self, *, max_force_N: float, display=None, workspace_min=None, workspace_max=None,
                 velocity_tau_s: float = 0.02):
        super().__init__(max_force_N=max_force_N)
        if not (velocity_tau_s > 0 and math.isfinite(velocity_tau_s)):
            raise InputError(f"velocity_tau_s: must be > 0, got {velocity_tau_s}")
        self.display = display
        if workspace_min is None:
            workspace_min = display.workspace_min if display is not None else DEFAULT_WORKSPACE_MIN
        if workspace_max is None:
            workspace_max = display.workspace_max if display is not None else DEFAULT_WORKSPACE_MAX
        self.workspace_min = np.asarray(workspace_min, dtype=float).reshape(3)
        self.workspace_max = np.asarray(workspace_max, dtype=float).reshape(3)
        if not np.all(self.workspace_max > self.workspace_min):
            raise InputError(f"workspace: min must be < max on every axis, got min {self.workspace_min.tolist()} "
                             f"max {self.workspace_max.tolist()}")
        self.velocity_tau_s = float(velocity_tau_s)
        self.last_force = np.zeros(3)
        self.headless = False
        self._own_display = None
        self._own_feed = None
        self._feed = None
        self._camera = None
        self._camera_size = (0, 0)
        self._pbuf = np.zeros(8)
        self._centre = 0.5 * (self.workspace_min + self.workspace_max)
        self._pos = self._centre.copy()
        self._vel = np.zeros(3)
        self._vraw = np.zeros(3)
        self._tmp = np.zeros(3)
        self._pref = self._centre.copy()
        self._tref = -math.inf
        self._last_seq = -1
        self._t_read = 0.0
        self._t0 = 0.0
        self._nan3 = np.full(3, np.nan)

    # ------------------------------------------------------------------ lifecycle
    def _open(self) -> DeviceInfo:
        from softnash_study.display import DisplayClient, DisplayUnavailable, InputFeed, is_headless

        source = "display"
        if self.display is not None:
            self._feed = self.display.pointer_feed
        elif is_headless():
            self._own_feed = InputFeed()
            self._feed = self._own_feed
            self.headless = True
            source = "injected"
        else:
            try:
                self._own_display = DisplayClient.start(workspace_min=self.workspace_min,
                                                        workspace_max=self.workspace_max, title="softnash (mouse)")
            except DisplayUnavailable as exc:
                raise DeviceError(f"mouse: {exc}") from None
            self._own_display.show_tracking()
            self._feed = self._own_display.pointer_feed
            source = "own window"
        self._pos[:] = self._centre
        self._pref[:] = self._centre
        self._vel[:] = 0.0
        self._vraw[:] = 0.0
        self._tref = -math.inf
        self._last_seq = -1
        self._t0 = self._t_read = time.monotonic()
        self.last_force[:] = 0.0
        return DeviceInfo(backend="mouse", model="mouse", simulated=True, max_force_N=BACKENDS["mouse"].max_force_N,
                          extra={"forces_rendered": False, "pointer": source})

    def _close(self) -> None:
        if self._own_display is not None:
            self._own_display.close()
            self._own_display = None
        if self._own_feed is not None:
            self._own_feed.close()
            self._own_feed = None
        self._feed = None

    # ------------------------------------------------------------------ 1 kHz path
    def _read(self, position_out: np.ndarray, velocity_out: np.ndarray) -> float:
        now = time.monotonic()
        seq = self._feed.pointer.read_into(self._pbuf, max_tries=50)
        if seq >= 0 and seq != self._last_seq and self._pbuf[6] == 1.0:
            self._last_seq = seq
            self._new_pointer_sample()
        if now - self._tref > STILL_AFTER_S:
            self._vraw[:] = 0.0
        a = 1.0 - math.exp(-max(now - self._t_read, 0.0) / self.velocity_tau_s)
        self._t_read = now
        v, tmp = self._vel, self._tmp
        np.subtract(self._vraw, v, out=tmp)
        tmp *= a
        v += tmp
        np.copyto(position_out, self._pos)
        np.copyto(velocity_out, v)
        if self._own_display is not None:
            self._own_display.publish(self._pos, self._nan3)
        return now - self._t0

    def _new_pointer_sample(self) -> None:
        b = self._pbuf
        w, h = int(b[2]), int(b[3])
        cam = self._camera_for(w, h)
        if cam is None:
            return
        # ray through the pointer meets the plane x = x_c (see the module docstring)
        du = (b[0] - cam.cx) / cam.focal_px
        dv = (b[1] - cam.cy) / cam.focal_px
        R = cam.R
        dx = R[0, 0] * du + R[1, 0] * dv + R[2, 0]
        dy = R[0, 1] * du + R[1, 1] * dv + R[2, 1]
        dz = R[0, 2] * du + R[1, 2] * dv + R[2, 2]
        if dx == 0.0:
            return
        s = (self._centre[0] - cam.eye[0]) / dx
        if not s > 0:
            return
        lo, hi = self.workspace_min, self.workspace_max
        p = self._pos
        depth = b[4] if math.isfinite(b[4]) else self._centre[0]
        p[0] = min(max(depth, lo[0]), hi[0])
        p[1] = min(max(cam.eye[1] + s * dy, lo[1]), hi[1])
        p[2] = min(max(cam.eye[2] + s * dz, lo[2]), hi[2])
        t = b[5]
        dt = t - self._tref
        if dt >= MIN_DIFF_DT_S:
            if math.isfinite(dt) and dt <= STILL_AFTER_S:
                self._vraw[:] = (p - self._pref) / dt
            else:
                self._vraw[:] = 0.0  # first sample, or after a pause: no velocity from the jump
            self._pref[:] = p
            self._tref = t

    def _camera_for(self, width: int, height: int):
        if (width, height) != self._camera_size:
            if width < 16 or height < 16:
                return None
            from softnash_study.display.projection import Camera

            self._camera = Camera.for_workspace(self.workspace_min, self.workspace_max, width=width, height=height)
            self._camera_size = (width, height)
        return self._camera

    def _write(self, force: np.ndarray) -> None:
        np.copyto(self.last_force, force)

    # ------------------------------------------------------------------ headless input
    @property
    def pointer_feed(self):
        """The pointer block this device reads (the display's, its own window's, or the headless one)."""
        if self._feed is None:
            raise DeviceError("mouse: device is not open")
        return self._feed

    def inject_pointer(self, *, x_px: float, y_px: float, depth_m: Optional[float] = None,
                       width: Optional[int] = None, height: Optional[int] = None,
                       time_s: Optional[float] = None) -> None:
        """Write a pointer sample as the display window would (headless tests and scripted pilots).

        ``depth_m`` defaults to the box's mid depth, ``width`` x ``height`` to 1024x768
        (or the display's window), ``time_s`` to now (``time.monotonic()``).
        """
        if width is None or height is None:
            if self.display is not None:
                width, height = self.display.size
            else:
                width, height = HEADLESS_SIZE
        self.pointer_feed.write_pointer(x_px=x_px, y_px=y_px, width=width, height=height,
                                        depth_m=self._centre[0] if depth_m is None else depth_m, time_s=time_s)
