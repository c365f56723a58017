"""``nidaqmx`` driver: NI X-Series (PCIe/PXIe) analog outputs + counter inputs in quadrature mode.

Hardware: three AO channels (``Dev1/ao0:2``, 0..10 V, 16 bit) drive the amplifiers' modulation
inputs; three counters (``Dev1/ctr0:2``) decode the TTL (or interpolated 1 Vpp -> TTL) scale
signals in X4 mode. Loop timing: the AO task runs hardware-timed single point
(``AcquisitionType.HW_TIMED_SINGLE_POINT``) at the sample rate; the counters are read once per
cycle (on-demand). USB X-Series devices do not support hardware-timed single point: use PCIe/PXIe.

There is no device-side watchdog here: the host-side supervisor is the only one, so keep
``watchdog_s`` short and wire the amplifiers' enable to something that drops when the PC does.

Requirements: ``pip install nidaqmx`` *and* NI's proprietary NI-DAQmx driver (Linux: Ubuntu
22.04/24.04, RHEL 9, openSUSE). Without the driver, :meth:`NidaqmxDriver.open` raises HardwareError
saying so; its tests skip with the same reason (``driver_absent_reason``). The channel-creation
calls below follow the nidaqmx-python API as documented; they have not been run against a card
here.
"""

from __future__ import annotations

import time

from micro_platform_control.errors import HardwareError
from micro_platform_hw import protocol as P
from micro_platform_hw.drivers.base import DeviceConfig, DeviceReading, Driver

__all__ = ['NidaqmxDriver', 'driver_absent_reason']


def driver_absent_reason() -> str | None:
    """None if nidaqmx and the NI-DAQmx driver are usable, else a one-line reason (used for
    skips)."""
    try:
        import nidaqmx.system  # noqa: PLC0415 (optional dependency)
    except ImportError:
        return (
            "the Python package 'nidaqmx' is not installed (pip install nidaqmx) and NI-DAQmx "
            "is required"
        )
    try:
        nidaqmx.system.System.local().driver_version  # noqa: B018 (raises without the driver)
    except Exception as exc:  # noqa: BLE001 (DaqNotFoundError and friends)
        return f'the NI-DAQmx driver is not installed ({type(exc).__name__}: {exc})'
    return None


class NidaqmxDriver(Driver):
    """AO task (3 channels, HWTSP) + 3 counter tasks (linear encoder, X4, ticks).

    ``device_address`` is the NI device name, e.g. ``Dev1`` (channels ao0..2, ctr0..2) or
    ``Dev1?ao=ao0:2&ctr=ctr0,ctr1,ctr2``.
    """

    name = 'nidaqmx'

    def __init__(
        self, address: str, *, sample_rate_hz: float, v_lo: float = 0.0, v_hi: float = 10.0
    ) -> None:
        dev, _, query = address.partition('?')
        opts = dict(part.split('=', 1) for part in query.split('&') if '=' in part)
        self.device = dev or 'Dev1'
        self.ao = f"{self.device}/{opts.get('ao', 'ao0:2')}"
        self.counters = [
            f'{self.device}/{c}' for c in opts.get('ctr', 'ctr0,ctr1,ctr2').split(',')
        ]
        if len(self.counters) != 3:
            raise HardwareError(f'nidaqmx driver: need 3 counters, got {self.counters}')
        self.sample_rate_hz = sample_rate_hz
        self.v_lo, self.v_hi = v_lo, v_hi
        self._ao_task = None
        self._ci_tasks: list = []
        self._t0 = time.monotonic()
        self._seq = 0
        self._safe = (0, 0, 0)

    def open(self) -> None:
        """Create the tasks; HardwareError with the reason if nidaqmx or the NI driver is
        missing."""
        reason = driver_absent_reason()
        if reason is not None:
            raise HardwareError(
                f'nidaqmx driver unavailable: {reason}. Use driver:=link with device_emulator '
                'for a run without NI hardware.'
            )
        import nidaqmx  # noqa: PLC0415
        from nidaqmx.constants import AcquisitionType, EncoderType, LengthUnits  # noqa: PLC0415

        try:
            self._ao_task = nidaqmx.Task()
            self._ao_task.ao_channels.add_ao_voltage_chan(
                self.ao, min_val=self.v_lo, max_val=self.v_hi
            )
            self._ao_task.timing.cfg_samp_clk_timing(
                self.sample_rate_hz, sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT
            )
            for ctr in self.counters:
                task = nidaqmx.Task()
                task.ci_channels.add_ci_lin_encoder_chan(
                    ctr, decoding_type=EncoderType.X_4, units=LengthUnits.TICKS, initial_pos=0.0
                )
                task.start()
                self._ci_tasks.append(task)
        except Exception as exc:  # noqa: BLE001 (DaqError)
            self.close()
            raise HardwareError(
                f'nidaqmx driver: cannot set up {self.ao} / {self.counters}: {exc}'
            ) from None

    def configure(self, config: DeviceConfig, *, now_s: float, timeout_s: float) -> DeviceReading:
        """Write the safe codes once, start the AO task and read the counters."""
        self._safe = config.safe_code
        reading = self.exchange(config.safe_code, enable=False, now_s=now_s)
        if reading is None:
            raise HardwareError('nidaqmx driver: first read failed')
        return reading

    def exchange(
        self, codes: tuple[int, int, int], *, enable: bool, now_s: float, keepalive: bool = False
    ) -> DeviceReading | None:
        """Write volts (codes converted back), wait for the sample clock, read the three
        counters."""
        if self._ao_task is None:
            raise HardwareError('nidaqmx driver: not open')
        out = codes if enable else self._safe
        volts = [float(v) for v in P.codes_to_volts(out, v_lo=self.v_lo, v_hi=self.v_hi)]
        sent = time.monotonic()
        self._ao_task.write(volts, auto_start=True)
        self._ao_task.wait_for_next_sample_clock()
        counts = tuple(int(round(task.read())) for task in self._ci_tasks)
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        now = time.monotonic()
        status = P.Status.CONFIGURED | (P.Status.ENABLED if enable else P.Status.NONE)
        return DeviceReading(
            self._seq,
            int((now - self._t0) * 1e6) & 0xFFFFFFFF,
            (counts[0], counts[1], counts[2]),
            tuple(out),
            status,  # type: ignore[arg-type]
            P.DeviceFault.NONE,
            sent,
            now,
        )

    def clear_fault(self, *, now_s: float, timeout_s: float) -> DeviceReading | None:
        """Nothing latches on the card; just take a fresh reading at the safe codes."""
        return self.exchange(self._safe, enable=False, now_s=now_s)

    def close(self) -> None:
        """Write the safe volts (best effort) and close every task."""
        if self._ao_task is not None:
            try:
                self._ao_task.write(
                    [
                        float(v)
                        for v in P.codes_to_volts(self._safe, v_lo=self.v_lo, v_hi=self.v_hi)
                    ]
                )
            except Exception:  # noqa: BLE001,S110 (closing anyway)
                pass
            self._ao_task.close()
            self._ao_task = None
        for task in self._ci_tasks:
            task.close()
        self._ci_tasks = []

    def describe(self) -> str:
        """Channels."""
        return f'nidaqmx {self.ao} + {",".join(self.counters)}'
