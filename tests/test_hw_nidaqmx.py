"""nidaqmx driver: clear failure where NI-DAQmx is absent; the hardware test skips with that
reason."""

from __future__ import annotations

import pytest

from micro_platform_control.errors import HardwareError
from micro_platform_hw.drivers import make_driver
from micro_platform_hw.drivers.nidaqmx_driver import driver_absent_reason

REASON = driver_absent_reason()


@pytest.mark.skipif(
    REASON is None, reason='NI-DAQmx is installed here; the absent-driver path does not apply'
)
def test_open_fails_with_a_clear_message_when_the_driver_is_absent() -> None:
    """open() (called by configure) raises HardwareError naming what is missing and the
    alternative."""
    drv = make_driver('nidaqmx', 'Dev1', sample_rate_hz=1000.0)
    with pytest.raises(HardwareError) as info:
        drv.open()
    text = str(info.value)
    assert 'nidaqmx driver unavailable' in text and REASON in text and 'driver:=link' in text


def test_address_parsing() -> None:
    """Channel lists come from the address; a wrong counter count is refused."""
    drv = make_driver('nidaqmx', 'Dev2?ao=ao1:3&ctr=ctr1,ctr2,ctr3', sample_rate_hz=1000.0)
    assert drv.describe() == 'nidaqmx Dev2/ao1:3 + Dev2/ctr1,Dev2/ctr2,Dev2/ctr3'
    with pytest.raises(HardwareError, match='need 3 counters'):
        make_driver('nidaqmx', 'Dev1?ctr=ctr0', sample_rate_hz=1000.0)


@pytest.mark.skipif(REASON is not None, reason=f'NI hardware test skipped: {REASON}')
def test_hardware_round_trip() -> None:  # pragma: no cover (needs an NI X-series card)
    """On a lab PC with a card: configure, hold the safe codes, read three counters."""
    from micro_platform_hw.drivers.base import DeviceConfig

    drv = make_driver('nidaqmx', 'Dev1', sample_rate_hz=1000.0)
    drv.open()
    try:
        reading = drv.configure(DeviceConfig(50, 6553, (0, 0, 0)), now_s=0.0, timeout_s=1.0)
        assert len(reading.counts) == 3
    finally:
        drv.close()
