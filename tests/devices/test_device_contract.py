"""One contract for every device backend: lifecycle, reads, the force bound, closed-device errors.

Each backend factory returns the device and a way to observe the force the backend
last received: the fake libdhd's record for ``omega6``, the ``last_force`` attribute
for ``sim`` and ``mouse``.  A backend whose module does not exist yet is skipped
(ImportError only); any other failure fails.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import pytest

from softnash_study.devices.base import Device
from softnash_study.errors import DeviceError

MAX_F = 10.0


class Backend(NamedTuple):
    device: Device
    last_force: Callable[[], np.ndarray]  # the force the backend last received, N
    close_count: Callable[[], int] | None  # how many releases reached the hardware layer, if observable


def _omega6(request) -> Backend:
    from softnash_study.devices.omega import Omega6Device

    fake = request.getfixturevalue("fake_dhd")
    # the fake's watchdog with a tolerance: this shared machine can hold a thread for 20+ ms (test_omega_firmware.py)
    request.getfixturevalue("monkeypatch").setenv("FAKE_DHD_WATCHDOG_SLACK_MS", "200")
    return Backend(Omega6Device(max_force_N=MAX_F), fake.last_force, lambda: fake.names().count("dhdClose"))


def _sim(request) -> Backend:
    try:
        from softnash_study.devices.sim import SimDevice
    except ImportError:
        pytest.skip("softnash_study.devices.sim is not there yet")
    dev = SimDevice(max_force_N=MAX_F)
    return Backend(dev, lambda: np.array(dev.last_force, dtype=float), None)


def _mouse(request) -> Backend:
    try:
        from softnash_study.devices.mouse import MouseDevice
    except ImportError:
        pytest.skip("softnash_study.devices.mouse is not there yet")
    request.getfixturevalue("monkeypatch").setenv("SDL_VIDEODRIVER", "dummy")  # headless: an injected pointer
    dev = MouseDevice(max_force_N=MAX_F)
    return Backend(dev, lambda: np.array(dev.last_force, dtype=float), None)


@pytest.fixture(params=["omega6", "sim", "mouse"])
def backend(request):
    b = {"omega6": _omega6, "sim": _sim, "mouse": _mouse}[request.param](request)
    yield b
    b.device.close()


def test_context_manager_opens_and_closes_with_zero_force(backend):
    dev = backend.device
    assert not dev.is_open
    with dev as d:
        assert d is dev and dev.is_open
        dev.send_force(np.array([1.0, -2.0, 3.0]))
        np.testing.assert_allclose(backend.last_force(), [1.0, -2.0, 3.0])
    assert not dev.is_open
    assert np.all(backend.last_force() == 0.0)


def test_close_is_idempotent_and_sends_zero_force(backend):
    dev = backend.device.open()
    dev.send_force(np.array([0.0, 4.0, 0.0]))
    dev.close()
    assert np.all(backend.last_force() == 0.0)
    dev.close()
    dev.close()
    assert not dev.is_open and np.all(backend.last_force() == 0.0)
    if backend.close_count is not None:
        assert backend.close_count() == 1


def test_open_is_idempotent(backend):
    dev = backend.device.open()
    assert dev.open() is dev and dev.is_open
    info = dev.info()
    assert info.backend == dev.backend and info.max_force_N >= MAX_F


def test_read_fills_the_arrays_with_finite_values_and_a_monotonic_clock(backend):
    dev = backend.device.open()
    p, v = np.full(3, np.nan), np.full(3, np.nan)
    times = []
    for _ in range(50):
        times.append(dev.read(p, v))
        assert p.shape == (3,) and v.shape == (3,)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
        dev.send_force(np.zeros(3))
    t = np.array(times)
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0) and t[-1] > t[0]


@pytest.mark.parametrize("force", [[30.0, 40.0, 0.0], [0.0, 0.0, -1e6], [7.0, 7.0, 7.0], [-9.9, 0.1, 0.0]])
def test_send_force_clips_the_norm_and_keeps_the_direction(backend, force):
    dev = backend.device.open()
    f = np.array(force)
    dev.send_force(f)
    got = backend.last_force()
    n = np.linalg.norm(f)
    assert np.linalg.norm(got) <= MAX_F * (1 + 1e-12)
    np.testing.assert_allclose(got, f * min(1.0, MAX_F / n), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(f, force)  # the caller's array is not modified


@pytest.mark.parametrize("force", [[np.nan, 0.0, 0.0], [0.0, np.inf, 1.0], [-np.inf, np.nan, 2.0]])
def test_non_finite_force_sends_zero(backend, force):
    dev = backend.device.open()
    dev.send_force(np.array([1.0, 1.0, 1.0]))
    dev.send_force(np.array(force))
    assert np.all(backend.last_force() == 0.0)


def test_operations_on_a_closed_device_raise(backend):
    dev = backend.device
    p, v = np.zeros(3), np.zeros(3)
    with pytest.raises(DeviceError):
        dev.read(p, v)
    with pytest.raises(DeviceError):
        dev.send_force(np.zeros(3))
    dev.open()
    dev.close()
    with pytest.raises(DeviceError):
        dev.read(p, v)
    with pytest.raises(DeviceError):
        dev.send_force(np.ones(3))
