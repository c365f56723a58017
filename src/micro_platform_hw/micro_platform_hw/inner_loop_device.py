"""The hardware bridge's device as the inner loop sees it: one exchange per sample, in the loop's own process.

:func:`bridge_device` is the ``device_factory`` of :class:`micro_platform_control.realtime.process.LoopProcess`
for hardware: it validates the bridge parameters (:func:`micro_platform_hw.config.validate_params`), builds
the same :class:`~micro_platform_hw.core.BridgeCore` the node uses (driver, safety supervisor, link monitor),
opens and configures the device, and arms the supervisor. Per sample of the loop::

    read():   core.cycle()            send the set-point the loop wrote last period (through the supervisor:
                                      validate, clamp, slew, watchdog), receive the scales the device latched
    write(v): core.command(v)         the loop's DAC volts, sent at the next cycle

so a voltage computed from the scales of sample k reaches the device at sample k + 1: one sample of
computation delay, the delay the ``*_d1`` laws are designed for. Every safety rule of the bridge applies
unchanged (the loop's own clamp is inside the same limits). A cycle without an answer gives ``None`` (the loop
holds its output); a fault the supervisor latches ramps the outputs to the safe voltage whatever the loop
writes. :meth:`BridgeDevice.park` ramps to safe at the end; :meth:`BridgeDevice.close` closes the device.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import MicroPlatformError
from micro_platform_hw.config import validate_params
from micro_platform_hw.core import BridgeCore
from micro_platform_hw.drivers import make_driver
from micro_platform_hw.safety import Fault

__all__ = ['BridgeDevice', 'bridge_device']


class BridgeDevice:
    """See the module docstring."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.cfg = validate_params(dict(params))
        cfg = self.cfg
        driver = make_driver(cfg.driver, cfg.device_address, sample_rate_hz=cfg.sample_rate_hz, v_lo=cfg.v_lo,
                             v_hi=cfg.v_hi, reply_wait_s=cfg.reply_wait_s, key_file=cfg.link_key_file)
        self.core = BridgeCore(driver, limits=cfg.limits, link=cfg.link, scale=cfg.scale, v_lo=cfg.v_lo,
                               v_hi=cfg.v_hi, device_watchdog_ms=cfg.device_watchdog_ms)
        self.last_fault: str | None = None

    def start(self) -> None:
        """Open and configure the device (raises HardwareError naming the device). The supervisor is armed at
        the loop's first sample (:meth:`read`): until then no frames flow, and the link and device watchdogs
        must not count that wait."""
        self.core.open(timeout_s=self.cfg.configure_timeout_s)
        self._armed = False

    def _arm(self) -> None:
        """Clear a device latch left from the wait (its watchdog ran), restart the link supervision, arm."""
        self.core.driver.clear_fault(now_s=self.core.clock(), timeout_s=0.2)
        self.core.monitor.start(self.core.clock())
        self.core.enable()
        self._armed = True

    def read(self) -> NDArray[np.float64] | None:
        """One exchange; the positions (m) the device latched, or None without an answer."""
        if not getattr(self, '_armed', False):
            self._arm()
        try:
            sample = self.core.cycle()
        except MicroPlatformError as exc:
            self.core.supervisor.latch(Fault.LINK_TIMEOUT, self.core.clock(), str(exc))
            return None
        if sample.new_faults:
            self.last_fault = f'{sample.new_faults.name}: {self.core.supervisor.fault_detail}'
        return sample.positions_m

    def write(self, volts: NDArray[np.float64]) -> None:
        """The loop's volts for the next exchange."""
        self.core.command([float(v) for v in volts])

    def park(self) -> bool:
        """Ramp the outputs to the safe voltage (bounded); True if reached."""
        return self.core.ramp_to_safe(period_s=1.0 / self.cfg.sample_rate_hz)

    def close(self) -> None:
        """Close the device."""
        self.core.close()

    def status(self) -> dict[str, Any]:
        """Supervisor state and counters (for the final report)."""
        sup = self.core.supervisor
        return {'state': sup.state.value, 'faults': sup.faults.name or 'NONE', 'fault_detail': sup.fault_detail,
                'cycles': self.core.stats.cycles, 'replies': self.core.stats.replies,
                'missed_replies': self.core.stats.missed}


def bridge_device(**params: Any) -> BridgeDevice:
    """``device_factory`` for the loop process: the bridge parameters as keyword arguments."""
    return BridgeDevice(params)
