"""Bridge parameters (ROS-free): names, defaults, validation, and the objects built from them.

The parameters are the node's table (:data:`micro_platform_control.params.tables.HARDWARE_BRIDGE`;
the generated ``config/hardware_bridge.yaml`` lists them with comments). :func:`validate_params`
adds the cross-checks and builds the :class:`BridgeConfig`; it runs in the node's parameter
callback after the table's checks (reject a bad set with the reason) and at configure time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.params.tables import BRIDGE_DEVICE_PARAMETERS
from micro_platform_hw.core import ScaleConversion
from micro_platform_hw.drivers import DRIVERS
from micro_platform_hw.safety import LinkLimits, SafetyLimits

__all__ = ['DEFAULTS', 'TRIGGERS', 'CLOCK_SOURCES', 'BridgeConfig', 'validate_params']

#: Parameter name -> default of the device and safety parameters (the table
#: :data:`micro_platform_control.params.tables.BRIDGE_DEVICE_PARAMETERS`; lists are per-channel
#: values).
DEFAULTS: dict[str, Any] = {
    spec.name: (list(spec.default) if spec.is_array else spec.default)
    for spec in BRIDGE_DEVICE_PARAMETERS
}

#: ``trigger``: ``timer`` samples at sample_rate_hz (hardware); ``command`` runs one cycle per
#: voltage command (hardware-in-the-loop with a lockstep emulator), with keep-alive cycles every
#: keepalive_period_s.
TRIGGERS = ('timer', 'command')
#: ``clock_source``: ``host`` stamps scales with the host clock (midpoint of the round trip);
#: ``device`` stamps them with the device's latch time since the first applied command and
#: publishes it on /clock.
CLOCK_SOURCES = ('host', 'device')


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the bridge needs, validated."""

    driver: str
    device_address: str
    sample_rate_hz: float
    limits: SafetyLimits
    link: LinkLimits
    scale: ScaleConversion
    v_lo: float
    v_hi: float
    device_watchdog_ms: int
    reply_wait_s: float
    configure_timeout_s: float
    diagnostics_rate_hz: float
    trigger: str = 'timer'
    clock_source: str = 'host'
    keepalive_period_s: float = 0.02
    start_wait_subscribers: tuple[tuple[str, int], ...] = ()
    start_wait_publishers: tuple[tuple[str, int], ...] = ()
    link_key_file: str = ''
    coarse_axes: bool = False  # coarse/state and coarse/position_cmd over the link (coarse_link)
    coarse_stale_s: float = 0.5
    coarse_parameters: str = (
        ''  # coarse_stage.yaml for travel and drive limits ('' = the packaged one)
    )


def _finite(name: str, value: Any, *, lo: float | None = None, hi: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f'parameter {name} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise InvalidInputError(f'parameter {name} must be finite, got {v}')
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InvalidInputError(f'parameter {name} = {v} outside [{lo}, {hi}]')
    return v


def _list3(name: str, value: Any, n: int = 3) -> list[float]:
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError):
        raise InvalidInputError(
            f'parameter {name} must be a list of {n} numbers, got {value!r}'
        ) from None
    if len(vals) != n:
        raise InvalidInputError(f'parameter {name} must have {n} entries, got {len(vals)}')
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise InvalidInputError(f'parameter {name} must be finite, got {vals}')
    return vals


def _topic_counts(name: str, value: Any) -> tuple[tuple[str, int], ...]:
    """Parse 'topic:n,topic:n' (empty: nothing to wait for)."""
    out = []
    for item in str(value).split(','):
        item = item.strip()
        if not item:
            continue
        topic, sep, n = item.rpartition(':')
        if not sep or not topic or not n.isdigit():
            raise InvalidInputError(
                f'parameter {name}: {item!r} is not topic:count (e.g. scales:2)'
            )
        out.append((topic, int(n)))
    return tuple(out)


def validate_params(params: Mapping[str, Any]) -> BridgeConfig:
    """Build a :class:`BridgeConfig` from parameter values (missing names take :data:`DEFAULTS`).

    Raises
    ------
    InvalidInputError
        Naming the parameter and the value.
    """
    p = {**DEFAULTS, **params}
    driver = str(p['driver'])
    if driver not in DRIVERS:
        raise InvalidInputError(
            f'parameter driver = {driver!r}; choose one of {", ".join(DRIVERS)}'
        )
    if driver == 'link':
        from micro_platform_hw.drivers.link import parse_address  # noqa: PLC0415
        from micro_platform_control.errors import HardwareError  # noqa: PLC0415

        try:
            parse_address(str(p['device_address']))
        except HardwareError as exc:
            raise InvalidInputError(f'parameter {exc}') from None
    rate = _finite('sample_rate_hz', p['sample_rate_hz'], lo=1.0, hi=20000.0)
    dac = _list3('dac_range_v', p['dac_range_v'], 2)
    if not dac[0] < dac[1]:
        raise InvalidInputError(
            f'parameter dac_range_v must be [low, high] with low < high, got {dac}'
        )
    sign = _list3('scale_sign', p['scale_sign'])
    if any(s not in (-1.0, 1.0) for s in sign):
        raise InvalidInputError(f'parameter scale_sign entries must be +1 or -1, got {sign}')
    try:
        limits = SafetyLimits(
            voltage_min=tuple(_list3('voltage_min', p['voltage_min'])),
            voltage_max=tuple(_list3('voltage_max', p['voltage_max'])),
            safe_voltage=tuple(_list3('safe_voltage', p['safe_voltage'])),
            slew_rate_v_per_s=_finite('slew_rate_v_per_s', p['slew_rate_v_per_s']),
            watchdog_s=_finite('watchdog_s', p['watchdog_s']),
            max_consecutive_rejects=int(
                _finite('max_consecutive_rejects', p['max_consecutive_rejects'], lo=1)
            ),
        )
        link = LinkLimits(
            reply_timeout_s=_finite('reply_timeout_s', p['reply_timeout_s']),
            stale_s=_finite('stale_s', p['stale_s']),
            max_scale_speed_m_s=_finite('max_scale_speed_m_s', p['max_scale_speed_m_s']),
        )
        scale = ScaleConversion(
            resolution_m=_finite('scale_resolution_m', p['scale_resolution_m']),
            sign=tuple(int(s) for s in sign),
        )  # type: ignore[arg-type]
    except InvalidInputError as exc:
        msg = str(exc)
        raise InvalidInputError(
            msg if msg.startswith('parameter') else f'parameter {msg}'
        ) from None
    if limits.watchdog_s < 2.0 / rate:
        raise InvalidInputError(
            f'parameter watchdog_s = {limits.watchdog_s} s is shorter than two sample '
            f'periods ({2.0 / rate} s)'
        )
    if min(limits.voltage_min) < dac[0] or max(limits.voltage_max) > dac[1]:
        raise InvalidInputError(
            f'parameter voltage_min/voltage_max {limits.voltage_min}..{limits.voltage_max} '
            f'outside dac_range_v {dac}'
        )
    wd_ms = int(_finite('device_watchdog_ms', p['device_watchdog_ms'], lo=1, hi=65535))
    if str(p['trigger']) not in TRIGGERS:
        raise InvalidInputError(
            f'parameter trigger = {p["trigger"]!r}; choose one of {", ".join(TRIGGERS)}'
        )
    if str(p['clock_source']) not in CLOCK_SOURCES:
        raise InvalidInputError(
            f'parameter clock_source = {p["clock_source"]!r}; choose one of '
            f'{", ".join(CLOCK_SOURCES)}'
        )
    keepalive = _finite('keepalive_period_s', p['keepalive_period_s'], lo=1e-4, hi=10.0)
    if keepalive * 1e3 >= wd_ms:
        raise InvalidInputError(
            f'parameter keepalive_period_s = {keepalive} s must be shorter than '
            f'device_watchdog_ms = {wd_ms} ms'
        )
    return BridgeConfig(
        driver=driver,
        device_address=str(p['device_address']),
        sample_rate_hz=rate,
        limits=limits,
        link=link,
        scale=scale,
        v_lo=dac[0],
        v_hi=dac[1],
        device_watchdog_ms=wd_ms,
        reply_wait_s=_finite('reply_wait_s', p['reply_wait_s'], lo=0.0, hi=0.1),
        configure_timeout_s=_finite(
            'configure_timeout_s', p['configure_timeout_s'], lo=0.01, hi=60
        ),
        diagnostics_rate_hz=_finite(
            'diagnostics_rate_hz', p['diagnostics_rate_hz'], lo=0.1, hi=100
        ),
        trigger=str(p['trigger']),
        clock_source=str(p['clock_source']),
        keepalive_period_s=keepalive,
        start_wait_subscribers=_topic_counts(
            'start_wait_subscribers', p['start_wait_subscribers']
        ),
        start_wait_publishers=_topic_counts('start_wait_publishers', p['start_wait_publishers']),
        link_key_file=str(p['link_key_file']),
        coarse_axes=bool(p['coarse_axes']),
        coarse_stale_s=_finite('coarse_stale_s', p['coarse_stale_s'], lo=1e-3, hi=60.0),
        coarse_parameters=str(p['coarse_parameters']),
    )
