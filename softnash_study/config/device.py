"""The protocol's ``device`` block: which backend, and the settings of the simulator and the Omega.6."""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from softnash_study.config.model import _Model
from softnash_study.devices.factory import BACKEND_NAMES

#: ``device.backend``: one of the registered backends (:data:`~softnash_study.devices.factory.BACKENDS`)
BackendName = Literal[BACKEND_NAMES]  # type: ignore[valid-type]


class SimSettings(_Model):
    """The simulated stylus: the stylus model's physics plus optional mismatch and sensor effects."""

    mass_scale: float = Field(1.0, gt=0, description="True mass / modelled mass (model mismatch).")
    damping_scale: float = Field(1.0, gt=0, description="True damping / modelled damping (model mismatch).")
    position_noise_m: float = Field(0.0, ge=0, description="Std of white noise on the position reading, m.")
    velocity_noise_m_s: float = Field(0.0, ge=0, description="Std of white noise on the velocity reading, m/s.")
    quantization_m: float = Field(0.0, ge=0, description="Encoder quantisation step of the position reading, m (0: none).")


class Omega6Settings(_Model):
    index: Optional[int] = Field(None, ge=0, description="Device index (dhdOpenID); null opens the first device.")
    gravity_compensation: bool = True
    watchdog_ms: Optional[int] = Field(
        20, ge=1, le=31, description="SDK watchdog: the device drops forces if not updated for this long, ms (1..31: dhdSetWatchdog takes 125 us ticks in a byte; null: off)."
    )
    brakes_on_close: bool = Field(True, description="Engage the electromagnetic brakes when the device is closed.")


class DeviceSettings(_Model):
    backend: BackendName = "sim"
    sim: SimSettings = SimSettings()
    omega6: Omega6Settings = Omega6Settings()
