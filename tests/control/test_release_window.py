"""The released worst case models the protocol's own velocity-estimator window (device.velocity_window_ms)."""

from __future__ import annotations

from pathlib import Path

from softnash_study.config.protocol import parse_protocol
from softnash_study.control.modes import compute_gains

ROOT = Path(__file__).resolve().parents[2]
TEXT = (ROOT / "protocols" / "softnash-omega6.yaml").read_text()


def _with_window(ms: int):
    assert "\ndevice:" not in TEXT or "velocity_window_ms" not in TEXT
    if "\ndevice:\n" in TEXT:
        return parse_protocol(TEXT.replace("\ndevice:\n", f"\ndevice:\n  velocity_window_ms: {ms}\n", 1))
    return parse_protocol(TEXT + f"\ndevice:\n  velocity_window_ms: {ms}\n")


def test_gains_use_the_protocols_velocity_window():
    default = compute_gains(parse_protocol(TEXT))
    wide = compute_gains(_with_window(60))
    for a, b in zip(default.modes, wide.modes):
        assert a.release.window_s == 0.020 and b.release.window_s == 0.060
    # a longer window is a longer delay in the velocity feedback: the undamped release of the softest
    # mode settles more slowly (or grows), never faster
    soft_a, soft_b = default.mode("NASH_8").release, wide.mode("NASH_8").release
    assert soft_b.spectral_radius > soft_a.spectral_radius
    # an explicit argument still wins
    assert compute_gains(_with_window(60), velocity_window_s=0.02).mode("NASH_8").release.window_s == 0.020
