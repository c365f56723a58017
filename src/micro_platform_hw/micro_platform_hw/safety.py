"""Host-side safety logic of the hardware bridge (ROS-free; time is always passed in as ``now_s``).

Pipeline applied to every voltage command, in this order (SPEC section 7):

1. **validate**: exactly three finite numbers, else the command is rejected and the state is
   unchanged (the last good set-point is held). ``max_consecutive_rejects`` rejects in a row latch
   ``REJECTS``.
2. **clamp**: first to the hard amplifier input range 0..10 V, then to the per-channel limits
   ``[voltage_min[i], voltage_max[i]]``; clamps are counted per channel.
3. **slew limit**: the applied output moves toward its goal by at most ``slew_rate_v_per_s * dt``
   per step, ``dt`` being the time since the previous step. Ramps to the safe voltage obey the same
   limit.
4. **watchdog**: in ``RUNNING``, no valid command for longer than ``watchdog_s`` latches
   ``HOST_WATCHDOG``.
5. **fault latch**: any fault sets the goal to the safe voltage and the state to ``FAULT``; it
   stays there until :meth:`SafetySupervisor.reset`, which is refused while the cause is still
   present.

States::

    DISABLED --enable--> ARMED --first valid command--> RUNNING
        ^                  |                               |
        +----disable-------+-------------------------------+      any state --fault--> FAULT
    FAULT --reset (cause gone)--> ARMED if enabled, else DISABLED

In ``DISABLED``, ``ARMED`` and ``FAULT`` the goal is the safe voltage. ``ARMED`` does not run the
watchdog: it waits for the controller's first command (so that a bridge started before its
controller does not trip).

The link supervision (:class:`LinkMonitor`) turns device replies into the link faults: no valid
reply for ``reply_timeout_s`` (``LINK_TIMEOUT``), the device's counter latch time not advancing for
``stale_s`` while replies arrive (``LINK_STALE``, e.g. frozen counters), an encoder jump faster
than ``max_scale_speed_m_s`` (``COUNT_JUMP``). :class:`DacReadbackCheck` compares what the device
says its DAC outputs with what the host sent (``DAC_MISMATCH``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntFlag
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import InvalidInputError

__all__ = [
    'HARD_MIN_V',
    'HARD_MAX_V',
    'BridgeState',
    'Fault',
    'SafetyLimits',
    'LinkLimits',
    'CommandVerdict',
    'validate_command',
    'clamp_volts',
    'slew_limit',
    'SafetySupervisor',
    'LinkMonitor',
    'DacReadbackCheck',
]

#: Hard range of the amplifier's analog modulation input (V).
HARD_MIN_V = 0.0
HARD_MAX_V = 10.0


class BridgeState(Enum):
    """Supervisor state (see the module docstring)."""

    DISABLED = 'DISABLED'
    ARMED = 'ARMED'
    RUNNING = 'RUNNING'
    FAULT = 'FAULT'


class Fault(IntFlag):
    """Latched fault causes (several may be latched at once)."""

    NONE = 0
    HOST_WATCHDOG = 1 << 0
    LINK_TIMEOUT = 1 << 1
    LINK_STALE = 1 << 2
    DEVICE_FAULT = 1 << 3
    ENCODER = 1 << 4
    REJECTS = 1 << 5
    COUNT_JUMP = 1 << 6
    DAC_MISMATCH = 1 << 7  # the device's dac_applied differs from what the host sent
    DEVICE_UNCONFIGURED = (
        1 << 8
    )  # a reply without CONFIGURED: the device restarted or lost its configuration


def _vec3(value: float | Sequence[float], name: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,):
        raise InvalidInputError(
            f'{name} must be one number or 3 numbers, got {np.asarray(value).tolist()}'
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f'{name} must be finite, got {arr.tolist()}')
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class SafetyLimits:
    """Validated safety parameters (V, V/s, s).

    Parameters
    ----------
    voltage_min, voltage_max : float or 3 floats
        Per-channel soft limits, inside the hard range 0..10 V, ``min < max``.
    safe_voltage : float or 3 floats
        Where outputs park when disabled or faulted; inside the soft limits.
    slew_rate_v_per_s : float
        Largest output rate of change (> 0).
    watchdog_s : float
        Longest gap between valid commands in ``RUNNING`` (> 0).
    max_consecutive_rejects : int
        Rejected commands in a row that latch ``REJECTS`` (>= 1).
    """

    voltage_min: tuple[float, float, float] = (0.0, 0.0, 0.0)
    voltage_max: tuple[float, float, float] = (10.0, 10.0, 10.0)
    safe_voltage: tuple[float, float, float] = (0.0, 0.0, 0.0)
    slew_rate_v_per_s: float = 1000.0
    watchdog_s: float = 0.1
    max_consecutive_rejects: int = 10

    def __post_init__(self) -> None:
        """Normalise to 3-tuples and check every constraint, naming the offending value."""
        lo = _vec3(self.voltage_min, 'voltage_min')
        hi = _vec3(self.voltage_max, 'voltage_max')
        safe = _vec3(self.safe_voltage, 'safe_voltage')
        for i in range(3):
            if not HARD_MIN_V <= lo[i] < hi[i] <= HARD_MAX_V:
                raise InvalidInputError(
                    f'channel {i + 1}: need {HARD_MIN_V} <= voltage_min < voltage_max <= '
                    f'{HARD_MAX_V} V, '
                    f'got voltage_min={lo[i]}, voltage_max={hi[i]}'
                )
            if not lo[i] <= safe[i] <= hi[i]:
                raise InvalidInputError(
                    f'channel {i + 1}: safe_voltage {safe[i]} V outside [{lo[i]}, {hi[i]}] V'
                )
        if not (math.isfinite(self.slew_rate_v_per_s) and self.slew_rate_v_per_s > 0):
            raise InvalidInputError(
                f'slew_rate_v_per_s must be finite and > 0, got {self.slew_rate_v_per_s!r}'
            )
        if not (math.isfinite(self.watchdog_s) and self.watchdog_s > 0):
            raise InvalidInputError(f'watchdog_s must be finite and > 0, got {self.watchdog_s!r}')
        if int(self.max_consecutive_rejects) < 1:
            raise InvalidInputError(
                f'max_consecutive_rejects must be >= 1, got {self.max_consecutive_rejects!r}'
            )
        object.__setattr__(self, 'voltage_min', lo)
        object.__setattr__(self, 'voltage_max', hi)
        object.__setattr__(self, 'safe_voltage', safe)


@dataclass(frozen=True)
class CommandVerdict:
    """What happened to one command: ``accepted`` (valid), ``applied`` (became the goal),
    ``clamped`` mask."""

    accepted: bool
    applied: bool
    reason: str
    clamped: tuple[bool, bool, bool] = (False, False, False)
    volts: tuple[float, float, float] | None = None


def validate_command(volts: object) -> tuple[NDArray[np.float64] | None, str]:
    """Check that ``volts`` is exactly three finite numbers.

    Returns ``(array, '')`` or ``(None, reason)``; never raises and never clamps a NaN.
    """
    try:
        arr = np.asarray(volts, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None, f'voltage command is not numeric: {volts!r:.80}'
    if arr.shape != (3,):
        return None, f'voltage command needs 3 values [V1, V2, V3], got {arr.size}'
    bad = [f'V{i + 1}={arr[i]}' for i in range(3) if not math.isfinite(arr[i])]
    if bad:
        return None, f'voltage command holds non-finite values: {", ".join(bad)}'
    return arr, ''


def clamp_volts(
    volts: NDArray[np.float64], limits: SafetyLimits
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Clamp to 0..10 V, then to the per-channel limits; returns (clamped volts, which channels
    were clamped)."""
    hard = np.clip(volts, HARD_MIN_V, HARD_MAX_V)
    soft = np.clip(hard, np.asarray(limits.voltage_min), np.asarray(limits.voltage_max))
    return soft, soft != volts


def slew_limit(
    previous: NDArray[np.float64], goal: NDArray[np.float64], max_step_v: float
) -> NDArray[np.float64]:
    """Move from ``previous`` toward ``goal`` by at most ``max_step_v`` per channel (``max_step_v
    >= 0``)."""
    return previous + np.clip(goal - previous, -max_step_v, max_step_v)


@dataclass
class _Counters:
    commands: int = 0
    rejected: int = 0
    ignored: int = 0
    clamped: list[int] = field(default_factory=lambda: [0, 0, 0])
    slew_limited_steps: int = 0
    faults: int = 0
    resets: int = 0


class SafetySupervisor:
    """The validate -> clamp -> slew -> watchdog -> latch state machine (see the module docstring).

    ``command(volts, now_s)`` offers a set-point; ``step(now_s)`` returns the volts to put on the
    DAC now. The output starts at the safe voltage in ``DISABLED``.
    """

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self._safe = np.asarray(limits.safe_voltage, dtype=float)
        self.state = BridgeState.DISABLED
        self.enabled = False
        self.faults = Fault.NONE
        self.fault_detail = ''
        self.output = self._safe.copy()
        self._goal = self._safe.copy()
        self._last_step_s: float | None = None
        self._last_cmd_s: float | None = None
        self._consecutive_rejects = 0
        self.counters = _Counters()
        self.transitions: list[tuple[float, str, str, str]] = []  # (now_s, from, to, reason)

    # ------------------------------------------------------------------ transitions
    def _go(self, state: BridgeState, now_s: float, reason: str) -> None:
        if state is not self.state:
            self.transitions.append((now_s, self.state.value, state.value, reason))
            self.state = state

    def enable(self, now_s: float) -> None:
        """Arm: commands are applied from the first valid one on (no effect while in FAULT)."""
        self.enabled = True
        if self.state is BridgeState.DISABLED:
            self._go(BridgeState.ARMED, now_s, 'enable')

    def disable(self, now_s: float) -> None:
        """Disarm: ramp to the safe voltage; a latched fault stays latched."""
        self.enabled = False
        self._goal = self._safe.copy()
        if self.state is not BridgeState.FAULT:
            self._go(BridgeState.DISABLED, now_s, 'disable')

    def latch(self, fault: Fault, now_s: float, detail: str) -> bool:
        """Latch ``fault`` (ramp to safe, state FAULT). Returns True if this cause was not latched
        before."""
        new = not (self.faults & fault)
        self.faults |= fault
        if new:
            self.counters.faults += 1
            self.fault_detail = (
                detail if self.state is not BridgeState.FAULT else f'{self.fault_detail}; {detail}'
            )
        self._goal = self._safe.copy()
        self._go(BridgeState.FAULT, now_s, f'{fault.name}: {detail}')
        return new

    def reset(self, now_s: float, *, causes_present: Fault = Fault.NONE) -> tuple[bool, str]:
        """Clear the latch if none of the latched causes is still present (``causes_present``).

        After a reset the output continues from its present (ramped) value; it goes back to ARMED
        if the bridge is enabled (the next valid command re-enables output), else DISABLED.
        """
        if self.state is not BridgeState.FAULT:
            return False, f'no fault latched (state {self.state.value})'
        still = self.faults & causes_present
        if still:
            return False, f'cause still present: {still.name}; fix it, then reset again'
        cleared = self.faults
        self.faults = Fault.NONE
        self.fault_detail = ''
        self._goal = self._safe.copy()
        self._consecutive_rejects = 0
        self._last_cmd_s = None
        self.counters.resets += 1
        self._go(
            BridgeState.ARMED if self.enabled else BridgeState.DISABLED,
            now_s,
            f'reset of {cleared.name}',
        )
        return True, f'cleared {cleared.name}; state {self.state.value}'

    # ------------------------------------------------------------------ commands and steps
    def command(self, volts: object, now_s: float) -> CommandVerdict:
        """Offer a set-point [V1, V2, V3] (absolute volts)."""
        self.counters.commands += 1
        arr, reason = validate_command(volts)
        if arr is None:
            self.counters.rejected += 1
            self._consecutive_rejects += 1
            if self._consecutive_rejects >= self.limits.max_consecutive_rejects:
                self.latch(
                    Fault.REJECTS,
                    now_s,
                    f'{self._consecutive_rejects} rejected commands in a row ({reason})',
                )
            return CommandVerdict(False, False, reason)
        self._consecutive_rejects = 0
        clamped, mask = clamp_volts(arr, self.limits)
        for i in range(3):
            self.counters.clamped[i] += int(mask[i])
        cm = (bool(mask[0]), bool(mask[1]), bool(mask[2]))
        out = (float(clamped[0]), float(clamped[1]), float(clamped[2]))
        if self.state in (BridgeState.ARMED, BridgeState.RUNNING):
            self._goal = clamped
            self._last_cmd_s = now_s
            if self.state is BridgeState.ARMED:
                self._go(BridgeState.RUNNING, now_s, 'first valid command')
            return CommandVerdict(True, True, 'clamped' if any(cm) else 'ok', cm, out)
        self.counters.ignored += 1
        return CommandVerdict(True, False, f'ignored in state {self.state.value}', cm, out)

    def check_watchdog(self, now_s: float) -> bool:
        """Latch HOST_WATCHDOG if RUNNING and the last valid command is older than
        ``watchdog_s``."""
        if (
            self.state is BridgeState.RUNNING
            and self._last_cmd_s is not None
            and now_s - self._last_cmd_s > self.limits.watchdog_s
        ):
            gap = now_s - self._last_cmd_s
            return self.latch(
                Fault.HOST_WATCHDOG,
                now_s,
                f'no voltage command for {gap:.3f} s (watchdog {self.limits.watchdog_s:.3f} s)',
            )
        return False

    def step(self, now_s: float) -> NDArray[np.float64]:
        """Output volts at ``now_s``: watchdog check, then slew-limited move toward the goal."""
        self.check_watchdog(now_s)
        goal = self._goal if self.state is BridgeState.RUNNING else self._safe
        dt = 0.0 if self._last_step_s is None else max(0.0, now_s - self._last_step_s)
        self._last_step_s = now_s
        new = slew_limit(self.output, goal, self.limits.slew_rate_v_per_s * dt)
        if np.any(new != goal):
            self.counters.slew_limited_steps += 1
        # the goal is inside the limits and the ramp stays between two points inside them
        self.output = np.clip(
            new, np.asarray(self.limits.voltage_min), np.asarray(self.limits.voltage_max)
        )
        return self.output.copy()

    def at_safe(self, *, tol_v: float = 1e-9) -> bool:
        """True if every output is at the safe voltage."""
        return bool(np.all(np.abs(self.output - self._safe) <= tol_v))


# ---------------------------------------------------------------------------------------------- li
@dataclass(frozen=True)
class LinkLimits:
    """Link supervision thresholds (s, m/s); see the module docstring.

    ``reply_timeout_s`` must allow a few ms of host scheduling jitter (measured p99 ~2-3 ms, max
    ~10 ms on a shared VM); ``max_scale_speed_m_s = 0`` disables the jump check.
    """

    reply_timeout_s: float = 0.1
    stale_s: float = 0.1
    max_scale_speed_m_s: float = 0.2

    def __post_init__(self) -> None:
        """Check positivity and finiteness."""
        for name in ('reply_timeout_s', 'stale_s'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f'{name} must be finite and > 0, got {v!r}')
        if not (math.isfinite(self.max_scale_speed_m_s) and self.max_scale_speed_m_s >= 0):
            raise InvalidInputError(
                f'max_scale_speed_m_s must be finite and >= 0, got {self.max_scale_speed_m_s!r}'
            )


class LinkMonitor:
    """Turn device replies (or their absence) into link faults; pure bookkeeping, time passed
    in."""

    def __init__(self, limits: LinkLimits, *, resolution_m: float) -> None:
        self.limits = limits
        self.resolution_m = resolution_m
        self._start_s: float | None = None
        self.last_reply_s: float | None = None
        self._last_dev_time_us: int | None = None
        self._dev_time_changed_s: float | None = None
        self._last_pos: NDArray[np.float64] | None = None

    def start(self, now_s: float) -> None:
        """Begin supervising (timeouts count from here)."""
        self._start_s = now_s
        self.last_reply_s = None
        self._last_dev_time_us = None
        self._dev_time_changed_s = now_s
        self._last_pos = None

    def on_reply(
        self,
        now_s: float,
        *,
        dev_time_us: int,
        dev_dt_s: float,
        positions_m: NDArray[np.float64],
        sampled: bool = True,
    ) -> tuple[Fault, str]:
        """Register a valid reply; returns a jump fault if the scales moved implausibly fast.

        ``sampled = False`` (the answer to a keep-alive frame of a lockstep device, whose time does
        not advance) counts as a reply but neither as evidence of stale counters nor for the jump
        check.
        """
        self.last_reply_s = now_s
        if not sampled:
            self._dev_time_changed_s = now_s
            return Fault.NONE, ''
        if self._last_dev_time_us is None or dev_time_us != self._last_dev_time_us:
            self._dev_time_changed_s = now_s
        self._last_dev_time_us = dev_time_us
        fault, detail = Fault.NONE, ''
        if self._last_pos is not None and self.limits.max_scale_speed_m_s > 0 and dev_dt_s >= 0:
            allowed = self.limits.max_scale_speed_m_s * dev_dt_s + 2 * self.resolution_m
            jump = np.abs(positions_m - self._last_pos)
            if np.any(jump > allowed):
                i = int(np.argmax(jump - allowed))
                fault = Fault.COUNT_JUMP
                detail = (
                    f'scale_{i + 1} jumped {jump[i]:.3e} m in {dev_dt_s:.4f} s '
                    f'(limit {self.limits.max_scale_speed_m_s} m/s)'
                )
        self._last_pos = positions_m.copy()
        return fault, detail

    def check(self, now_s: float) -> tuple[Fault, str]:
        """LINK_TIMEOUT if no valid reply for ``reply_timeout_s``, LINK_STALE if counters stopped
        latching."""
        if self._start_s is None:
            return Fault.NONE, ''
        ref = self.last_reply_s if self.last_reply_s is not None else self._start_s
        if now_s - ref > self.limits.reply_timeout_s:
            return Fault.LINK_TIMEOUT, (
                f'no valid reply from the device for {now_s - ref:.3f} s '
                f'(timeout {self.limits.reply_timeout_s:.3f} s)'
            )
        if (
            self._dev_time_changed_s is not None
            and now_s - self._dev_time_changed_s > self.limits.stale_s
        ):
            return Fault.LINK_STALE, (
                f'device counter time stuck at {self._last_dev_time_us} us for '
                f'{now_s - self._dev_time_changed_s:.3f} s (stale limit {self.limits.stale_s:.3f} '
                's)'
            )
        return Fault.NONE, ''

    def healthy(self, now_s: float) -> bool:
        """True if a fresh reply with advancing counters was seen (the link causes are gone)."""
        return self.check(now_s)[0] is Fault.NONE and self.last_reply_s is not None


class DacReadbackCheck:
    """Compare the device's ``dac_applied`` with what the host sent (``DAC_MISMATCH``).

    Per reply to a set-point: while the device reports SLEW_LIMITED it is still moving toward its
    goal, and only the duration is checked (longer than a full-range ramp at its slew limit plus
    ``margin_s`` is a fault; the duration restarts after a gap between replies longer than that,
    e.g. while the bridge is inactive, and whenever the applied codes equal, within
    ``tolerance_codes``, the codes of the frame before: a device that follows a moving set-point
    one frame behind reports SLEW_LIMITED on every reply, because its reply leaves before the new
    codes took effect, but it is not stuck). Otherwise the applied codes must equal the expected
    ones within ``tolerance_codes``: the codes sent if the device reports ENABLED, else the safe
    codes. A device that reports ENABLED while the host sent the frame without ENABLE is a fault
    too. Replies to non-set-point frames (``sent_codes`` None) are not checked.
    """

    def __init__(
        self,
        *,
        safe_codes: tuple[int, int, int],
        slew_codes_per_ms: int,
        tolerance_codes: int = 1,
        margin_s: float = 0.1,
    ) -> None:
        self.safe_codes = np.asarray(safe_codes, dtype=np.int64)
        self.tolerance_codes = int(tolerance_codes)
        self.max_slewing_s = 65535.0 / max(1, int(slew_codes_per_ms)) * 1e-3 + margin_s
        self._slewing_since: float | None = None
        self._last_s: float | None = None
        self._previous_sent: NDArray[np.int64] | None = None

    def check(
        self,
        *,
        now_s: float,
        sent_codes: Sequence[int] | None,
        sent_enable: bool,
        applied: Sequence[int],
        enabled: bool,
        slew_limited: bool,
    ) -> tuple[Fault, str]:
        """``(Fault.DAC_MISMATCH, detail)`` or ``(Fault.NONE, '')`` for one reply."""
        if sent_codes is None:
            return Fault.NONE, ''
        if self._last_s is not None and now_s - self._last_s > self.max_slewing_s:
            self._slewing_since = None
        self._last_s = now_s
        if enabled and not sent_enable:
            return (
                Fault.DAC_MISMATCH,
                'device reports its outputs enabled, but the host sent them disabled',
            )
        previous, self._previous_sent = self._previous_sent, np.asarray(sent_codes, dtype=np.int64)
        if slew_limited:
            if previous is not None and np.all(
                np.abs(np.asarray(applied, dtype=np.int64) - previous) <= self.tolerance_codes
            ):
                self._slewing_since = None  # it reached the frame before: following, not stuck
            if self._slewing_since is None:
                self._slewing_since = now_s
            elif now_s - self._slewing_since > self.max_slewing_s:
                return Fault.DAC_MISMATCH, (
                    f'device reports slew limiting for {now_s - self._slewing_since:.3f} s '
                    f'(a full-range ramp takes {self.max_slewing_s:.3f} s)'
                )
            return Fault.NONE, ''
        self._slewing_since = None
        expected = np.asarray(sent_codes, dtype=np.int64) if enabled else self.safe_codes
        diff = np.abs(np.asarray(applied, dtype=np.int64) - expected)
        if np.any(diff > self.tolerance_codes):
            i = int(np.argmax(diff))
            return Fault.DAC_MISMATCH, (
                f'device applies code {int(applied[i])} on channel {i + 1}, expected '
                f'{int(expected[i])} ({"sent" if enabled else "safe"}; tolerance '
                f'{self.tolerance_codes} code)'
            )
        return Fault.NONE, ''
