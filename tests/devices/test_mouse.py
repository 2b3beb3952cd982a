"""The mouse backend: pointer -> position, depth command, filtered velocity, forces recorded not felt."""

from __future__ import annotations

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import math
import time

import numpy as np
import pytest

from softnash_study.devices.factory import open_device
from softnash_study.devices.mouse import DEFAULT_WORKSPACE_MAX, DEFAULT_WORKSPACE_MIN, MouseDevice
from softnash_study.display import Camera, DisplayClient, project
from softnash_study.errors import DeviceError

LO, HI = np.array(DEFAULT_WORKSPACE_MIN), np.array(DEFAULT_WORKSPACE_MAX)
CENTRE = 0.5 * (LO + HI)


def _read(dev):
    p, v = np.empty(3), np.empty(3)
    t = dev.read(p, v)
    return p, v, t


def _pixel(point, width=1024, height=768):
    return project(np.asarray(point, float), Camera.for_workspace(LO, HI, width=width, height=height))


def test_contract_basics_headless():
    dev = MouseDevice(max_force_N=10.0)
    with dev:
        info = dev.info()
        assert (info.backend, info.model, info.simulated) == ("mouse", "mouse", True)
        assert info.extra["forces_rendered"] is False and info.max_force_N >= 10.0
        p, v, t0 = _read(dev)
        np.testing.assert_array_equal(p, CENTRE)  # no pointer yet: at rest in the middle
        np.testing.assert_array_equal(v, 0.0)
        _, _, t1 = _read(dev)
        assert t1 >= t0 >= 0
        dev.send_force(np.array([1.0, -2.0, 0.5]))
        np.testing.assert_array_equal(dev.last_force, [1.0, -2.0, 0.5])
        dev.send_force(np.array([30.0, 40.0, 0.0]))
        assert np.linalg.norm(dev.last_force) == pytest.approx(10.0)
        np.testing.assert_allclose(dev.last_force / 10.0, [0.6, 0.8, 0.0])
        dev.send_force(np.array([np.nan, 0.0, 0.0]))
        np.testing.assert_array_equal(dev.last_force, 0.0)
        dev.send_force(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(dev.last_force, 0.0)  # close commands zero force
    with pytest.raises(DeviceError):
        _read(dev)
    dev.close()  # idempotent


def test_registered_backend_and_force_limit():
    dev = open_device("mouse", max_force_N=10.0)
    try:
        assert isinstance(dev, MouseDevice) and dev.is_open
    finally:
        dev.close()
    with pytest.raises(DeviceError, match="limit"):
        MouseDevice(max_force_N=50.0).open()


def test_pointer_maps_to_the_point_under_it():
    rng = np.random.default_rng(5)
    with MouseDevice(max_force_N=10.0) as dev:
        for _ in range(5):
            q = rng.uniform(LO + 0.005, HI - 0.005)
            q[0] = CENTRE[0]  # on the mid-depth plane the cursor sits exactly under the pointer
            u, v = _pixel(q)
            dev.inject_pointer(x_px=u, y_px=v)
            p, _, _ = _read(dev)
            np.testing.assert_allclose(p, q, atol=1e-9)
        # depth comes from the depth command, independently of y and z
        dev.inject_pointer(x_px=u, y_px=v, depth_m=0.03)
        p2, _, _ = _read(dev)
        np.testing.assert_allclose(p2, [0.03, q[1], q[2]], atol=1e-9)
        # a pointer or depth outside the box is clamped to it
        dev.inject_pointer(x_px=-5000, y_px=-5000, depth_m=1.0)
        p3, _, _ = _read(dev)
        np.testing.assert_allclose(p3, [HI[0], LO[1], HI[2]])
        # another window size maps through that window's camera
        q[1:] = [0.01, -0.02]
        u, v = _pixel(q, 1920, 1080)
        dev.inject_pointer(x_px=u, y_px=v, width=1920, height=1080)
        np.testing.assert_allclose(_read(dev)[0], q, atol=1e-9)


def test_velocity_is_the_filtered_finite_difference():
    speed = 0.05  # m/s along +y
    with MouseDevice(max_force_N=10.0, velocity_tau_s=0.02) as dev:
        t_start = time.monotonic()
        y0 = -0.02
        vs = []
        while (t := time.monotonic()) - t_start < 0.4:
            q = np.array([CENTRE[0], y0 + speed * (t - t_start), 0.0])
            u, v = _pixel(q)
            dev.inject_pointer(x_px=u, y_px=v, time_s=t)  # a 60 Hz display would write about every 16 ms
            end = t + 1 / 60
            while True:  # at least one read, also when a loaded machine kept this process off the CPU past `end`
                _, vel, _ = _read(dev)
                if time.monotonic() >= end:
                    break
                time.sleep(0.001)
            vs.append(vel.copy())
        late = np.array(vs[len(vs) // 2:])
        np.testing.assert_allclose(late[:, 1].mean(), speed, rtol=0.1)
        assert np.all(np.abs(late[:, [0, 2]]) < 1e-9)
        # the pointer stops: after the still time the velocity decays to zero
        stop = time.monotonic() + 0.4
        while time.monotonic() < stop:
            _, vel, _ = _read(dev)
            time.sleep(0.002)
        assert abs(vel[1]) < 0.01 * speed


def test_reads_the_pointer_of_a_running_display():
    client = DisplayClient.start(workspace_min=[-0.04, -0.05, -0.03], workspace_max=[0.04, 0.05, 0.03])
    try:
        dev = MouseDevice(max_force_N=10.0, display=client)
        with dev:
            assert dev.info().extra["pointer"] == "display"
            np.testing.assert_array_equal(dev.workspace_min, [-0.04, -0.05, -0.03])
            q = np.array([0.0, 0.02, 0.01])
            u, v = project(q, client.camera)
            dev.inject_pointer(x_px=u, y_px=v)  # into the display's own pointer block
            assert client.pointer().valid and client.pointer().width == client.size[0]
            np.testing.assert_allclose(_read(dev)[0], q, atol=1e-9)
    finally:
        client.close()


def test_bad_settings():
    from softnash_study.errors import InputError

    with pytest.raises(InputError, match="velocity_tau_s"):
        MouseDevice(max_force_N=10.0, velocity_tau_s=0.0)
    with pytest.raises(InputError, match="workspace"):
        MouseDevice(max_force_N=10.0, workspace_min=[0, 0, 0], workspace_max=[0.1, 0.1, -0.1])
    assert math.isfinite(MouseDevice(max_force_N=1.0).max_force_N)
