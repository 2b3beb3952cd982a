"""Protocol block ``start``: where the handle must be before a trial's countdown (go-to-start).

Before each countdown the handle must be within ``radius_mm`` of the trial's first target
point ``q[0]``.  The participant window shows the cursor and the start point; on devices
with an idle service (the Omega.6) an optional guiding spring helps:

    F = -k (p - q[0]) - b p',   scaled to ||F|| <= guide_force_N <= 2 N

(``k = guide_stiffness_N_per_m``; 0 N turns the spring off).  ``timeout_s`` ends the wait
(null: wait until the handle is there or the experimenter stops the session).
"""

from __future__ import annotations

from typing import Optional

from pydantic import Field

from softnash_study.config.protocol_base import _Model


class GoToStart(_Model):
    """Before each countdown: the handle within ``radius_mm`` of the first target point."""

    radius_mm: float = Field(10.0, gt=0, le=100, description="The handle must be this close to the trial's first target point, mm.")
    guide_force_N: float = Field(1.0, ge=0, le=2, description="Bound of the guiding spring towards the start point, N (0: none; at most 2 N).")
    guide_stiffness_N_per_m: float = Field(100.0, gt=0, le=1000, description="Stiffness of the guiding spring, N/m.")
    timeout_s: Optional[float] = Field(None, gt=0, description="Give up waiting after this long, s (null: wait).")
