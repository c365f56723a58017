"""Hardware drivers behind one interface (:class:`~micro_platform_hw.drivers.base.Driver`)."""

from __future__ import annotations

from micro_platform_control.errors import HardwareError
from micro_platform_hw.drivers.base import DeviceConfig, DeviceReading, Driver

__all__ = ['DRIVERS', 'make_driver', 'Driver', 'DeviceConfig', 'DeviceReading']

DRIVERS = ('link', 'nidaqmx')


def make_driver(
    name: str,
    address: str,
    *,
    sample_rate_hz: float,
    v_lo: float = 0.0,
    v_hi: float = 10.0,
    reply_wait_s: float = 0.0005,
    key_file: str = '',
) -> Driver:
    """Build the driver called ``name`` for ``address`` (HardwareError for an unknown name; for
    ``link`` a KeyFileError if ``key_file`` is missing, readable by others or malformed)."""
    if name == 'link':
        from micro_platform_hw.drivers.link import LinkDriver  # noqa: PLC0415
        from micro_platform_hw.link_crypto import load_key_file  # noqa: PLC0415

        return LinkDriver(address, key=load_key_file(key_file), reply_wait_s=reply_wait_s)
    if name == 'nidaqmx':
        from micro_platform_hw.drivers.nidaqmx_driver import NidaqmxDriver  # noqa: PLC0415

        return NidaqmxDriver(address, sample_rate_hz=sample_rate_hz, v_lo=v_lo, v_hi=v_hi)
    raise HardwareError(f'driver {name!r} unknown; choose one of {", ".join(DRIVERS)}')
