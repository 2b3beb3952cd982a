"""The Omega.6 backend against a fake libdhd.so compiled from tests/fake_dhd/fake_dhd.c.

The fake logs every SDK call with its arguments; the tests assert the exact call
sequence, the forces the "device" received, the SDK error path and the library
lookup.  Without gcc these tests fail (they are not skipped).
"""

from __future__ import annotations

import ctypes
import math
import re
import shutil
import time
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from fakedhd import HEADER, FakeDhd, library_path
from softnash_study.cli import app
from softnash_study.devices import dhd
from softnash_study.devices.omega import Omega6Device, watchdog_ticks
from softnash_study.errors import DeviceError, InputError

DT = 0.001  # the fake's default clock step and trajectory step
AMP, FREQ = 0.005, 0.5  # the fake's default trajectory


def fake_position(k: int) -> np.ndarray:
    """The fake's documented trajectory: p_i = A sin(2 pi f k dt + 2 pi i / 3)."""
    ph = 2 * math.pi * FREQ * k * DT
    return np.array([AMP * math.sin(ph + 2 * math.pi * i / 3) for i in range(3)])


def fake_velocity(k: int) -> np.ndarray:
    ph = 2 * math.pi * FREQ * k * DT
    return np.array([2 * math.pi * FREQ * AMP * math.cos(ph + 2 * math.pi * i / 3) for i in range(3)])


def steps(dev, forces):
    p, v = np.full(3, np.nan), np.full(3, np.nan)
    out = []
    for f in forces:
        t = dev.read(p, v)
        out.append((p.copy(), v.copy(), t))
        dev.send_force(np.asarray(f, dtype=float))
    return out


def bare(**kw) -> Omega6Device:
    """An Omega6Device without its idle service: the bare call sequence, deterministic (the sessions
    always run the service; tests/devices/test_omega_firmware.py tests it)."""
    return Omega6Device(idle_service=False, **kw)


def open_sequence(dev_id: int = 0, *, max_force: float = 10.0, gravity: int = 1, watchdog_ticks_: int | None = 160,
                  open_call: tuple = ("dhdOpen", ())) -> list[tuple]:
    """The calls the backend must make to open, as documented in omega.py."""
    i = str(dev_id)
    seq = [open_call, ("dhdGetSystemType", (i,)), ("dhdGetSystemName", (i,)), ("dhdGetSDKVersion", ()),
           ("dhdGetSerialNumber", (i,)), ("dhdGetVersion", (i,)), ("dhdGetComMode", (i,)), ("dhdIsLeftHanded", (i,)),
           ("dhdGetEffectorMass", (i,)), ("dhdSetMaxForce", (repr(max_force) if max_force % 1 else f"{max_force:g}", i)),
           ("dhdSetGravityCompensation", (str(gravity), i))]
    if watchdog_ticks_ is not None:
        seq += [("dhdEnableExpertMode", ()), ("dhdSetWatchdog", (str(watchdog_ticks_), i)), ("dhdGetWatchdog", (i,)),
                ("dhdDisableExpertMode", ())]
    seq += [("dhdConfigLinearVelocity", ("20", "0", i)), ("dhdGetStatus", (i,)), ("dhdEnableForce", ("1", i)),
            ("dhdSetForce", ("0", "0", "0", i)), ("dhdGetComFreq", (i,))]
    return seq


def step_calls(force, dev_id: int = 0, *, first: bool = False) -> list[tuple]:
    """One servo step; the first after the open also polls the status, and its velocity estimate times
    out (one position update in the window), which the backend reads with dhdErrorGetLast."""
    i = str(dev_id)
    return ([("dhdGetStatus", (i,))] if first else []) + [
        ("dhdGetPositionAndOrientationRad", (i,)), ("dhdGetLinearVelocity", (i,))] + (
        [("dhdErrorGetLast", ())] if first else []) + [
        ("dhdGetButton", ("0", i)), ("dhdGetTime", ()), ("dhdSetForce", tuple(f"{x:.17g}" for x in force) + (i,))]


def all_steps(forces, dev_id: int = 0) -> list[tuple]:
    return sum((step_calls(f, dev_id, first=k == 0) for k, f in enumerate(forces)), [])


def close_calls(dev_id: int = 0, *, brakes: bool = True) -> list[tuple]:
    i = str(dev_id)
    seq = [("dhdSetForce", ("0", "0", "0", i))]
    if brakes:
        seq.append(("dhdSetBrakes", ("1", i)))
    return seq + [("dhdStop", (i,)), ("dhdClose", (i,))]


def logged(fake: FakeDhd) -> list[tuple]:
    return [(c.name, c.args) for c in fake.calls()]


# --------------------------------------------------------------------------- bindings


_C_TYPES = {"int": ctypes.c_int, "double": ctypes.c_double, "const char*": ctypes.c_char_p, "void": None,
            "char": ctypes.c_byte, "uchar": ctypes.c_ubyte, "unsigned char": ctypes.c_ubyte,
            "int *": ctypes.POINTER(ctypes.c_int), "double *": ctypes.POINTER(ctypes.c_double),
            "ushort *": ctypes.POINTER(ctypes.c_ushort), "bool": ctypes.c_bool,
            "unsigned char *": ctypes.POINTER(ctypes.c_ubyte)}


def header_prototypes() -> dict[str, tuple]:
    text = re.sub(r"/\*.*?\*/", "", HEADER.read_text(), flags=re.S)
    protos = {}
    for ret, name, args in re.findall(r"^\s*(const char\*|int|double|void|bool)\s+(dhd\w+)\s*\(([^)]*)\);", text, re.M):
        argtypes = []
        for a in args.split(","):
            a = a.strip()
            if a in ("", "void"):
                continue
            m = re.match(r"(unsigned char|uchar|ushort|double|int|char)\s*(\*?)\s*\w+(\[\w+\])?$", a)
            assert m, f"cannot parse argument {a!r} of {name}"
            pointer = m.group(2) or m.group(3)  # an array argument is a pointer in C
            argtypes.append(_C_TYPES[m.group(1) + (" *" if pointer else "")])
        protos[name] = (_C_TYPES[ret], tuple(argtypes))
    return protos


def test_bindings_match_the_dhdc_header():
    header = header_prototypes()
    assert set(header) == set(dhd.PROTOTYPES)
    for name, (restype, argtypes) in dhd.PROTOTYPES.items():
        assert header[name] == (restype, argtypes), name


def test_watchdog_ticks_are_125_us_steps():
    for ms in (1, 5, 20, 31):
        n = watchdog_ticks(ms)
        assert abs(n * 0.125 - ms) <= 0.0625 and 1 <= n <= 255
    assert watchdog_ticks(31.875) == 255


# --------------------------------------------------------------------------- call sequence


def test_exact_call_sequence_open_steps_close(fake_dhd):
    forces = [[1.0, 2.0, 3.0], [0.5, -0.25, 0.0], [-1.0, 0.0, 2.0]]
    dev = bare(max_force_N=10.0)
    with dev:
        steps(dev, forces)
    expected = open_sequence() + all_steps(forces) + close_calls()
    assert logged(fake_dhd) == expected
    assert not fake_dhd.is_open()


def test_open_by_index_passes_that_id_everywhere(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_DEVICE_COUNT", "3")
    with pytest.warns(UserWarning, match="without the device watchdog"):
        dev = bare(max_force_N=4.5, index=2, gravity_compensation=False, watchdog_ms=None, brakes_on_close=False)
        dev.open()
    with dev:
        steps(dev, [[0.0, 0.0, 1.0]])
    expected = (open_sequence(2, max_force=4.5, gravity=0, watchdog_ticks_=None, open_call=("dhdOpenID", ("2",)))
                + all_steps([[0.0, 0.0, 1.0]], 2) + close_calls(2, brakes=False))
    assert logged(fake_dhd) == expected


def test_prepare_trial_checks_the_status_and_reenables_after_a_watchdog_force_off(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_WATCHDOG_SLACK_MS", "0")  # the documented 20 ms exactly
    with bare(max_force_N=10.0) as dev:
        n = len(fake_dhd.calls())
        dev.prepare_trial(None)
        assert logged(fake_dhd)[n:] == [("dhdGetStatus", ("0",))]  # forces on: nothing else
        time.sleep(0.05)  # no commands: the 20 ms watchdog turns forces off
        n = len(fake_dhd.calls())
        dev.prepare_trial(None)
        assert logged(fake_dhd)[n:] == [("dhdGetStatus", ("0",)), ("dhdEnableForce", ("1", "0")),
                                        ("dhdSetForce", ("0", "0", "0", "0"))]


def test_info_reports_the_sdk(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_SDK", "3.14.0.1681")
    monkeypatch.setenv("FAKE_DHD_SERIAL", "4321")
    monkeypatch.setenv("FAKE_DHD_COM_FREQ_KHZ", "2.5")
    with Omega6Device(max_force_N=10.0) as dev:
        info = dev.info()
        assert (info.backend, info.model, info.simulated, info.max_force_N) == ("omega6", "omega.6", False, 12.0)
        assert (info.sdk_version, info.serial) == ("3.14.0-1681", "4321")
        assert dev.com_rate_hz() == 2500.0  # read after commands, not at open (the SDK counts them between calls)
        assert info.extra["watchdog_ms"] == 20.0


# --------------------------------------------------------------------------- per-step values and bounds


def test_read_returns_the_device_state_and_clock(fake_dhd):
    with bare(max_force_N=10.0) as dev:
        out = steps(dev, [[0, 0, 0]] * 50)
    for k, (p, v, t) in enumerate(out):
        np.testing.assert_allclose(p, fake_position(k), rtol=0, atol=1e-15)
        if k > 0:  # at k = 0 the estimator's window holds one update: no velocity (a late sample)
            np.testing.assert_allclose(v, fake_velocity(k), rtol=0, atol=1e-15)
        assert t == pytest.approx(100.0 + k * DT, abs=1e-12)


def test_force_bound_on_what_the_device_receives(fake_dhd):
    rng = np.random.default_rng(3)
    sent = rng.normal(scale=8.0, size=(300, 3))
    with bare(max_force_N=5.0) as dev:
        steps(dev, sent)
    received = fake_dhd.forces()[1:-1]  # the first is the open's zero force, the last close()'s
    assert len(received) == len(sent)
    for f_in, f_out in zip(sent, received):
        n_in = np.linalg.norm(f_in)
        assert np.linalg.norm(f_out) <= 5.0 * (1 + 1e-12)
        # unchanged below the bound; scaled along the same direction above it
        np.testing.assert_allclose(f_out, f_in * min(1.0, 5.0 / n_in), rtol=1e-12, atol=1e-12)
    assert ("dhdSetMaxForce", ("5", "0")) in logged(fake_dhd)


def test_hot_path_creates_no_ctypes_objects(fake_dhd, monkeypatch):
    dev = bare(max_force_N=10.0).open()
    try:
        def boom(*a, **k):
            raise AssertionError("a ctypes object was created in the 1 kHz path")

        for name in ("byref", "pointer", "c_double", "c_int", "c_byte", "cast"):
            monkeypatch.setattr(ctypes, name, boom)
        steps(dev, [[1.0, 0.0, 0.0]] * 20)
    finally:
        monkeypatch.undo()
        dev.close()


# --------------------------------------------------------------------------- SDK errors


def test_read_failing_mid_run_raises_with_the_sdk_string_and_close_zeroes_force(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_FAIL_CALL", "dhdGetPositionAndOrientationRad")
    monkeypatch.setenv("FAKE_DHD_FAIL_AT", "5")
    monkeypatch.setenv("FAKE_DHD_FAIL_MSG", "USB cable unplugged")
    dev = bare(max_force_N=10.0).open()
    steps(dev, [[0.0, 0.0, 2.0]] * 4)
    with pytest.raises(DeviceError, match=r"dhdGetPositionAndOrientationRad failed: USB cable unplugged \(DHD_ERROR_COM\)"):
        steps(dev, [[0.0, 0.0, 2.0]])
    assert fake_dhd.last_force()[2] == 2.0
    n = len(fake_dhd.calls())
    dev.close()
    assert logged(fake_dhd)[n:] == close_calls()
    assert np.all(fake_dhd.last_force() == 0.0) and not fake_dhd.is_open()
    dev.close()  # idempotent: nothing more reaches the SDK
    assert len(fake_dhd.calls()) == n + len(close_calls())


def test_disconnect_close_attempts_every_release_call_without_masking_the_error(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_FAIL_CALL", "dhdGetLinearVelocity")
    monkeypatch.setenv("FAKE_DHD_FAIL_AT", "3")
    monkeypatch.setenv("FAKE_DHD_FAIL_STICKY", "1")
    dev = bare(max_force_N=10.0)
    with pytest.raises(DeviceError, match="dhdGetLinearVelocity failed: communication error"):
        with dev:
            steps(dev, [[1.0, 0.0, 0.0]] * 5)
    calls = [c for c in fake_dhd.calls() if not c.name.startswith("dhdError")]
    # (the first velocity read after the open times out: one update in the estimator's window)
    failed = [i for i, c in enumerate(calls) if c.rc == "-1" and c.name == "dhdGetLinearVelocity"][1:]
    assert calls[failed[0]].name == "dhdGetLinearVelocity"
    # after the failure: close()'s zero force, brakes, stop, close -- each attempted, each failing
    assert [(c.name, c.rc) for c in calls[failed[0] + 1:]] == [
        ("dhdSetForce", "-1"), ("dhdSetBrakes", "-1"), ("dhdStop", "-1"), ("dhdClose", "-1")]
    assert not dev.is_open


def test_failing_release_on_a_healthy_device_is_reported(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_FAIL_CALL", "dhdStop")
    monkeypatch.setenv("FAKE_DHD_FAIL_AT", "1")
    dev = Omega6Device(max_force_N=10.0).open()
    with pytest.raises(DeviceError, match="dhdStop failed"):
        dev.close()
    assert fake_dhd.names()[-1] == "dhdClose" and not fake_dhd.is_open()


def test_no_device_found(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_NO_DEVICE", "1")
    with pytest.raises(DeviceError, match=r"dhdOpen\(\) failed: no device found .*udev"):
        Omega6Device(max_force_N=10.0).open()
    assert [n for n in fake_dhd.names() if not n.startswith("dhdError")] == ["dhdOpen"]


def test_open_failing_midway_releases_the_device(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_FAIL_CALL", "dhdConfigLinearVelocity")
    monkeypatch.setenv("FAKE_DHD_FAIL_AT", "1")
    monkeypatch.setenv("FAKE_DHD_FAIL_MSG", "device busy")
    dev = Omega6Device(max_force_N=10.0)
    with pytest.raises(DeviceError, match="dhdConfigLinearVelocity failed: device busy"):
        dev.open()
    names = [n for n in fake_dhd.names() if not n.startswith("dhdError")]
    assert "dhdEnableForce" not in names
    assert names[-3:] == ["dhdSetBrakes", "dhdStop", "dhdClose"] and not fake_dhd.is_open()
    assert not dev.is_open


@pytest.mark.parametrize("code,name", [(60, "Falcon"), (104, "sigma.7"), (91, "unknown")])
def test_refuses_devices_that_are_not_delta_or_omega(fake_dhd, monkeypatch, code, name):
    monkeypatch.setenv("FAKE_DHD_TYPE", str(code))
    with pytest.raises(DeviceError, match=f"{name} \\(system type {code}\\), not a Force Dimension delta/omega"):
        Omega6Device(max_force_N=10.0).open()
    names = fake_dhd.names()
    assert "dhdEnableForce" not in names and "dhdSetMaxForce" not in names
    assert names[-1] == "dhdClose" and not fake_dhd.is_open()


@pytest.mark.parametrize("code,name", [(35, "omega.7"), (33, "omega.3"), (63, "delta.3")])
def test_warns_for_other_delta_omega_models(fake_dhd, monkeypatch, code, name):
    monkeypatch.setenv("FAKE_DHD_TYPE", str(code))
    with pytest.warns(UserWarning, match=f"{re.escape(name)} \\(system type {code}\\), not an Omega.6"):
        dev = Omega6Device(max_force_N=10.0).open()
    assert dev.info().model == name
    dev.close()


def test_accepts_the_left_handed_omega6_silently(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_TYPE", "36")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with Omega6Device(max_force_N=10.0) as dev:
            assert dev.info().extra["system_type"] == 36


def test_sdk_without_watchdog_warns_and_runs(fake_dhd, monkeypatch):
    fake = FakeDhd(library_path("no_watchdog"))
    fake.reset()
    monkeypatch.setenv("SOFTNASH_DHD_LIB", fake.path)
    with pytest.warns(UserWarning, match="no dhdSetWatchdog"):
        with Omega6Device(max_force_N=10.0) as dev:
            steps(dev, [[0, 0, 1.0]])
    names = fake.names()
    assert "dhdEnableExpertMode" not in names and names[-1] == "dhdClose"
    assert dev.info().extra["watchdog_ms"] == "off"
    fake.reset()


def test_bad_settings_name_the_field():
    with pytest.raises(InputError, match="watchdog_ms"):
        Omega6Device(max_force_N=10.0, watchdog_ms=40)
    with pytest.raises(InputError, match="index"):
        Omega6Device(max_force_N=10.0, index=-1)
    with pytest.raises(InputError, match="max_force_N"):
        Omega6Device(max_force_N=float("nan"))


def test_max_force_above_the_omega6_limit_is_refused(fake_dhd):
    with pytest.raises(DeviceError, match="exceeds the omega.6's limit of 12 N"):
        Omega6Device(max_force_N=15.0).open()
    assert not fake_dhd.is_open()


# --------------------------------------------------------------------------- library lookup


@pytest.fixture
def sdk_tree(tmp_path):
    """A fake SDK folder with two library versions, and a separate explicit copy."""
    libdir = tmp_path / "sdk" / "lib" / "release" / f"lin-{__import__('platform').machine()}-gcc"
    libdir.mkdir(parents=True)
    src = library_path()
    for version in ("3.10.0", "3.17.5"):
        shutil.copy(src, libdir / f"libdhd.so.{version}")
    explicit = tmp_path / "explicit" / "libdhd.so"
    explicit.parent.mkdir()
    shutil.copy(src, explicit)
    return tmp_path / "sdk", libdir, explicit


def test_lookup_order(sdk_tree):
    sdk, libdir, explicit = sdk_tree
    none = lambda: None  # noqa: E731
    both = {"SOFTNASH_DHD_LIB": str(explicit), "FDSDK": str(sdk)}
    assert dhd.find_dhd_library(environ=both, system_lookup=none) == (str(explicit), "SOFTNASH_DHD_LIB")
    assert dhd.find_dhd_library(environ={"FDSDK": str(sdk)}, system_lookup=none) == (
        str(libdir / "libdhd.so.3.17.5"), "FDSDK")
    (libdir / "libdhd.so").symlink_to(libdir / "libdhd.so.3.10.0")
    assert dhd.find_dhd_library(environ={"FDSDK": str(sdk)}, system_lookup=none).path == str(libdir / "libdhd.so")
    assert dhd.find_dhd_library(environ={"FDSDK": str(sdk / "nowhere")}, system_lookup=lambda: "libdhd.so.3") == (
        "libdhd.so.3", "system")
    with pytest.raises(DeviceError, match="SOFTNASH_DHD_LIB=.*missing.so: no such file"):
        dhd.find_dhd_library(environ={"SOFTNASH_DHD_LIB": str(sdk / "missing.so")}, system_lookup=none)


def test_missing_library_says_how_to_install(monkeypatch):
    monkeypatch.delenv("SOFTNASH_DHD_LIB", raising=False)
    monkeypatch.delenv("FDSDK", raising=False)
    monkeypatch.setattr(dhd, "_system_library", lambda: None)
    with pytest.raises(DeviceError) as exc:
        Omega6Device(max_force_N=10.0).open()
    msg = str(exc.value)
    assert "\n" not in msg
    for part in ("libdhd.so not found", "forcedimension.com", "FDSDK=", "SOFTNASH_DHD_LIB=", "udev", "1451"):
        assert part in msg
    res = CliRunner().invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0.01"])
    assert res.exit_code == 4 and res.stderr.startswith("Error: Force Dimension SDK library libdhd.so not found")


def test_device_opens_through_the_fdsdk_layout(fake_dhd, sdk_tree, monkeypatch):
    sdk, libdir, _ = sdk_tree
    monkeypatch.delenv("SOFTNASH_DHD_LIB")
    monkeypatch.setenv("FDSDK", str(sdk))
    with Omega6Device(max_force_N=10.0) as dev:
        assert dev.info().extra["library"] == str(libdir / "libdhd.so.3.17.5")


# --------------------------------------------------------------------------- softnash device check


@pytest.fixture
def loaded_machine(fake_dhd, monkeypatch):
    """The fake's watchdog with a tolerance: on this shared machine the OS alone can hold a thread for
    20+ ms (see tests/devices/test_omega_firmware.py); the device check's own figures are not at stake."""
    monkeypatch.setenv("FAKE_DHD_WATCHDOG_SLACK_MS", "200")
    monkeypatch.setenv("FAKE_DHD_COM_FREQ_KHZ", "4.0")


def test_device_check_healthy(fake_dhd, loaded_machine):
    res = CliRunner().invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0.05"])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "omega6: omega.6, serial 1234" in out and "SDK version: 3.17.5-0" in out
    assert "communication rate (SDK): 4000 Hz" in out and out.rstrip().endswith("healthy")
    n = int(re.search(r"read (\d+) samples", out).group(1))
    assert n == 50 and fake_dhd.names().count("dhdGetTime") == n
    assert all(np.all(f == 0) for f in fake_dhd.forces())  # no --test-force: zero force only
    assert not fake_dhd.is_open()


def test_device_check_test_force_is_bounded_and_faded(fake_dhd, loaded_machine):
    res = CliRunner().invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0.06", "--test-force", "1.5"])
    assert res.exit_code == 0, res.output
    forces = np.array(fake_dhd.forces())
    assert np.all(forces[:, :2] == 0) and np.all(forces[:, 2] >= 0)
    fz = forces[:, 2]
    assert fz.max() <= 1.5 + 1e-12 and fz.max() == pytest.approx(1.5)
    assert fz[0] == 0 and fz[-1] == 0  # starts and ends without force
    # continuity: no step larger than the raised cosine's steepest slope allows (pi/2 * N / T_f * dt)
    t_f = 0.06 / 3
    assert np.max(np.abs(np.diff(fz))) <= math.pi / 2 * 1.5 / t_f * 1e-3 * (1 + 1e-9)


def test_device_check_errors(fake_dhd, loaded_machine, monkeypatch):
    runner = CliRunner()
    res = runner.invoke(app, ["device", "check", "--device", "omega6", "--test-force", "5"])
    assert res.exit_code == 2 and "--test-force" in res.stderr
    res = runner.invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0"])
    assert res.exit_code == 2 and "--seconds" in res.stderr
    monkeypatch.setenv("FAKE_DHD_FAIL_CALL", "dhdGetLinearVelocity")
    monkeypatch.setenv("FAKE_DHD_FAIL_AT", "40")
    monkeypatch.setenv("FAKE_DHD_FAIL_MSG", "USB cable unplugged")
    res = runner.invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0.05"])
    assert res.exit_code == 4
    assert res.stderr.strip() == "Error: omega6: dhdGetLinearVelocity failed: USB cable unplugged (DHD_ERROR_COM)"
    assert np.all(fake_dhd.last_force() == 0) and not fake_dhd.is_open()


def test_device_check_warns_for_other_models(fake_dhd, loaded_machine, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_TYPE", "35")
    res = CliRunner().invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0.02"])
    assert res.exit_code == 0
    assert res.stderr.startswith("Warning: omega6: the connected device is omega.7")


def test_device_check_with_the_protocol_settings(fake_dhd, loaded_machine, tmp_path):
    from pathlib import Path

    text = (Path(__file__).parents[2] / "protocols" / "quick.yaml").read_text()
    text = text.replace("backend: sim", "backend: omega6").replace("watchdog_ms: 20", "watchdog_ms: 10")
    proto = tmp_path / "p.yaml"
    proto.write_text(text)
    res = CliRunner().invoke(app, ["device", "check", "--protocol", str(proto), "--seconds", "0.02"])
    assert res.exit_code == 0, res.output
    calls = logged(fake_dhd)
    assert ("dhdSetWatchdog", ("80", "0")) in calls and ("dhdSetMaxForce", ("10", "0")) in calls


def test_device_check_on_the_simulator():
    try:
        import softnash_study.devices.sim  # noqa: F401
    except ImportError:
        pytest.skip("softnash_study.devices.sim is not there yet")
    res = CliRunner().invoke(app, ["device", "check", "--device", "sim", "--seconds", "0.05", "--test-force", "1"])
    assert res.exit_code == 0, res.output
    assert "device: sim" in res.stdout and res.stdout.rstrip().endswith("healthy")


# --------------------------------------------------------------------------- the real device


@pytest.mark.hardware
def test_real_omega6_reads_a_position():
    with Omega6Device(max_force_N=2.0) as dev:
        info = dev.info()
        assert info.model and info.sdk_version
        p, v = np.full(3, np.nan), np.full(3, np.nan)
        t0 = dev.read(p, v)
        dev.send_force(np.zeros(3))
        t1 = dev.read(p, v)
        assert np.all(np.isfinite(p)) and np.all(np.abs(p) < 0.2)  # inside the Omega.6 workspace, m
        assert np.all(np.isfinite(v)) and t1 >= t0
