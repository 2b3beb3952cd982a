"""The backend registry (devices/factory.py): every backend loads, builds itself from a protocol,
and everything that lists backends (the protocol schema, --device help) derives from it."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import Protocol, load_protocol
from softnash_study.devices import factory
from softnash_study.devices.base import Device
from softnash_study.errors import BackendUnavailable, DeviceError, InputError


@pytest.mark.parametrize("name", factory.BACKEND_NAMES)
def test_every_registered_backend_imports_and_is_a_device(name):
    """Fails (does not skip) when a backend's module or class no longer loads."""
    cls = factory.device_class(name)
    assert issubclass(cls, Device) and cls.backend == name


@pytest.mark.parametrize("name", factory.BACKEND_NAMES)
def test_every_backend_builds_itself_from_the_protocol(name, quick_yaml):
    p = load_protocol(quick_yaml).protocol
    dev = factory.make_device(name, p, participant="P01")
    assert isinstance(dev, Device) and not dev.is_open
    assert dev.max_force_N == p.safety.max_force_N
    assert factory.make_device(name, None, max_force_N=1.5).max_force_N == 1.5


def test_the_sim_device_draws_the_participant_of_its_id(quick_yaml):
    """Two IDs give two simulated people; the same ID the same one (the study simulator's seed)."""
    from softnash_study.simulator.participant import participant_seed

    p = load_protocol(quick_yaml).protocol
    a, b = (factory.make_device("sim", p, participant=pid) for pid in ("P01", "P02"))
    assert a.participant_seed == participant_seed(p.study.seed, "P01") != b.participant_seed


def test_a_backend_that_does_not_load_is_one_named_error(monkeypatch):
    monkeypatch.setitem(factory.BACKENDS, "broken", factory.Backend("softnash_study.devices.no_such_module:X", 12.0))
    with pytest.raises(BackendUnavailable) as exc:
        factory.device_class("broken")
    msg = str(exc.value)
    assert isinstance(exc.value, DeviceError) and exc.value.exit_code == 4
    assert "\n" not in msg and msg.startswith("--device broken: the backend cannot be loaded (ModuleNotFoundError")
    monkeypatch.setitem(factory.BACKENDS, "noclass", factory.Backend("softnash_study.devices.sim:NoSuchClass", 12.0))
    with pytest.raises(BackendUnavailable, match="AttributeError"):
        factory.device_class("noclass")


def test_an_unknown_backend_is_a_usage_error():
    with pytest.raises(InputError, match=r"--device: unknown backend 'nope', choose one of sim, omega6, mouse"):
        factory.device_class("nope")


def test_the_schema_and_the_help_list_the_registry():
    schema = Protocol.model_json_schema()
    assert schema["$defs"]["DeviceSettings"]["properties"]["backend"]["enum"] == list(factory.BACKEND_NAMES)
    res = CliRunner().invoke(app, ["run", "--help"], terminal_width=200)
    assert f"Device backend: {factory.backend_help()}" in " ".join(res.stdout.split())
    assert factory.backend_help() == "sim, omega6 or mouse"


def test_a_protocol_may_not_ask_a_backend_for_more_than_its_limit(quick_yaml):
    data = load_protocol(quick_yaml).protocol.model_dump()
    data["safety"]["max_force_N"] = factory.BACKENDS["sim"].max_force_N + 0.5
    with pytest.raises(ValueError, match="must not exceed the sim limit of 12.0 N"):
        Protocol.model_validate(data)
    data["safety"]["max_force_N"] = factory.BACKENDS["sim"].max_force_N
    assert Protocol.model_validate(data).safety.max_force_N == 12.0


def test_the_omega6_takes_its_protocol_block_and_the_session_policy(quick_yaml):
    """What the protocol's device block says reaches the device, and so does what a session asks at open."""
    from softnash_study.devices.base import OpenPolicy

    data = load_protocol(quick_yaml).protocol.model_dump()
    data["device"].update(velocity_window_ms=35, omega6={"index": 2, "gravity_compensation": False, "watchdog_ms": 10,
                                                         "brakes_on_close": False, "status_period_s": 0.02,
                                                         "calibration_timeout_s": 7.0})
    p = Protocol.model_validate(data)
    said = []
    dev = factory.make_device("omega6", p, opening=OpenPolicy(watchdog_required=True, calibration="wait",
                                                              on_message=said.append))
    assert (dev.index, dev.gravity_compensation, dev.watchdog_ms, dev.brakes_on_close) == (2, False, 10, False)
    assert (dev.velocity_window_ms, dev.status_period_s, dev.calibration_timeout_s) == (35, 0.02, 7.0)
    assert dev.period_s == p.trial.dt and dev.max_force_N == p.safety.max_force_N
    assert (dev.watchdog_required, dev.calibration, dev.on_message) == (True, "wait", said.append)
    bare = factory.make_device("omega6", None, max_force_N=2.0)
    assert (bare.watchdog_required, bare.calibration, bare.index) == (False, "refuse", None)


def test_the_mouse_maps_into_the_protocols_workspace(quick_yaml):
    p = load_protocol(quick_yaml).protocol
    dev = factory.make_device("mouse", p)
    assert dev.workspace_min.tolist() == list(p.safety.workspace.min_m)
    assert dev.workspace_max.tolist() == list(p.safety.workspace.max_m)


def test_the_sim_device_builds_its_participants_trial_from_the_target_and_the_mode(quick_yaml):
    """The session hands the device only a TrialContext; the trial equals the study simulator's for that ID."""
    import numpy as np

    from softnash_study.config.targets import generate_target
    from softnash_study.control.modes import compute_gains
    from softnash_study.devices.base import TrialContext
    from softnash_study.servo.trial import StopFlag, run_trial
    from softnash_study.simulator.batch import TrialSpec, simulate_batch
    from softnash_study.simulator.participant import participant_seed

    p = load_protocol(quick_yaml).protocol
    n = 800
    p = p.model_copy(update={"trial": p.trial.model_copy(update={"duration_s": n / p.trial.sample_rate_hz})})
    mode = compute_gains(p).mode(p.mode_names[-1])
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=9)
    with factory.make_device("sim", p, participant="P07") as dev:
        dev.prepare_trial(TrialContext(target=target, mode=mode, seed=9, n_samples=n))
        out = run_trial(device=dev, protocol=p, mode=mode, target=target, trial_index=1, seed=9, realtime=False,
                        stop=StopFlag())
    ref = simulate_batch(p, [TrialSpec("P07", participant_seed(p.study.seed, "P07"), 1, mode.name, 9)],
                         n_samples=n, dtype=np.float64)[0]
    for k in ("position", "velocity", "force", "flags"):
        assert np.array_equal(out.record.samples[k], ref.samples[k]), k
