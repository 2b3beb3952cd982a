"""Protocol block ``device``: the backend and its settings (simulator, Omega.6).

Settings added after the first release are optional (``None`` means the default below), so
protocols that do not set them keep their hash (config/protocol.py ``canonical_json``).

``velocity_window_ms`` is the window of the Force Dimension SDK's velocity estimator
(``dhdConfigLinearVelocity``, default 20 ms): the Omega.6 configures it and the simulated
sensor computes its velocity with the same window (:mod:`softnash_study.control.estimator`).
"""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from softnash_study.config.protocol_base import _Model
from softnash_study.devices.factory import BACKEND_NAMES

#: ``device.backend``: one of the registered backends (:data:`~softnash_study.devices.factory.BACKENDS`)
BackendName = Literal[BACKEND_NAMES]  # type: ignore[valid-type]


class SimSettings(_Model):
    """The simulated stylus: the stylus model's physics plus optional mismatch and sensor effects."""

    mass_scale: float = Field(1.0, gt=0, description="True mass / modelled mass (model mismatch).")
    damping_scale: float = Field(1.0, gt=0, description="True damping / modelled damping (model mismatch).")
    position_noise_m: float = Field(0.0, ge=0, description="Std of white noise on the position reading, m.")
    velocity_noise_m_s: float = Field(0.0, ge=0, description="Std of white noise added to the velocity reading "
                                      "(the SDK's windowed estimate of the measured positions), m/s.")
    quantization_m: float = Field(0.0, ge=0, description="Encoder quantisation step of the position reading, m (0: none).")


class Omega6Settings(_Model):
    index: Optional[int] = Field(None, ge=0, description="Device index (dhdOpenID); null opens the first device.")
    gravity_compensation: bool = True
    watchdog_ms: Optional[int] = Field(
        20, ge=1, le=31, description="SDK watchdog: the device drops forces if not updated for this long, ms (1..31: dhdSetWatchdog takes 125 us ticks in a byte; null: off)."
    )
    brakes_on_close: bool = Field(True, description="Engage the electromagnetic brakes when the device is closed.")
    status_period_s: Optional[float] = Field(None, gt=0, le=0.1, description="dhdGetStatus at least this often (force-off detection), s (null: 0.05).")
    calibration_timeout_s: Optional[float] = Field(None, gt=0, description="How long an interactive session waits for the experimenter to calibrate an uncalibrated device, s (null: 120).")


#: defaults of the optional settings
VELOCITY_WINDOW_MS = 20  # dhdc.h DHD_VELOCITY_WINDOW
STATUS_PERIOD_S = 0.05
CALIBRATION_TIMEOUT_S = 120.0


class DeviceSettings(_Model):
    backend: BackendName = "sim"
    velocity_window_ms: Optional[int] = Field(None, ge=1, le=200, description="Window of the SDK's velocity estimator (dhdConfigLinearVelocity), ms; the simulator uses the same (null: the SDK's default, 20).")
    sim: SimSettings = SimSettings()
    omega6: Omega6Settings = Omega6Settings()

    @property
    def velocity_window(self) -> int:
        """The estimator window in ms (the SDK's default when not set)."""
        return VELOCITY_WINDOW_MS if self.velocity_window_ms is None else self.velocity_window_ms
