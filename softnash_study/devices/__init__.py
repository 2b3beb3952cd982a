"""Device backends behind one interface (:mod:`softnash_study.devices.base`), listed in one
registry (:mod:`softnash_study.devices.factory`)."""

from softnash_study.devices.base import Device, DeviceInfo, OpenPolicy, TrialContext
from softnash_study.devices.factory import BACKENDS, make_device, open_device

__all__ = ["BACKENDS", "Device", "DeviceInfo", "OpenPolicy", "TrialContext", "make_device", "open_device"]
