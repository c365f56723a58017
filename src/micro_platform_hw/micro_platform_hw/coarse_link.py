"""The coarse axes over the device link (ROS-free): wire units, the board's coarse drives, the
host's side.

Frames (layout in ``docs/hw_protocol.md``, :mod:`micro_platform_hw.protocol`): the host sends
CMD_COARSE_SET (0x04: set-points of Y_C1..3 and their velocity feedforward, i32 fixed point, 1 nm
and 1 nm/s per LSB) just before the CMD_SET of the same sample; it is authenticated and sequenced
like every frame and is not answered on its own. From the first CMD_COARSE_SET of a session on, the
device sends RSP_COARSE_STATE (0x82: encoder positions, velocities, the set-point in force, status)
just before every RSP_STATE, with the same ``echo_seq`` and ``dev_time_us``: the coarse state of
the same sample as the scale counts. A device without coarse axes drops CMD_COARSE_SET as a bad
frame and never sends RSP_COARSE_STATE; a host that never sends CMD_COARSE_SET never receives one
(link protocol v2 without coarse axes is unchanged).

- :class:`CoarseDrives` is the board's side (used by the emulator): the three axes of the core's
  model (:class:`micro_platform_control.coarse.CoarseStage`, parameters from
  ``coarse_stage.yaml``), stepped once per plant sample with the set-point in force, set-points
  outside the travel clamped (LIMIT bits), held at the encoders (velocity 0) when the session
  starts, on a fine-stage fault and without ENABLE; a stall can be injected
  (``stall_leg``/``stall_after_s``, device time, or :meth:`CoarseDrives.stall`). The true pose of
  the mechanism is ``FK(M X_f, Y_c)`` as in the simulator
  (:mod:`micro_platform_control.dual_stage`).
- :class:`CoarseChannel` is the host's side (used by the bridge): command validation (non-finite
  rejected naming the field; positions outside the travel clamped to it, their feedforward set to
  0; velocities clamped to the drive limit; each counted), stale commands held, the set-point frame
  of every sample, the read-back check of the set-point the device reports in force (a mismatch
  latches DAC_MISMATCH: the voltages ramp to safe and the axes hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.coarse import CoarseAxisParameters, CoarseStage, load_coarse_parameters
from micro_platform_control.errors import HardwareError, InvalidInputError
from micro_platform_hw import protocol as P
from micro_platform_hw.core import BridgeCore, Sample
from micro_platform_hw.safety import BridgeState, Fault

__all__ = [
    'to_wire',
    'from_wire',
    'CoarseDeviceConfig',
    'CoarseDrives',
    'CoarseReading',
    'CoarseVerdict',
    'CoarseChannel',
    'COARSE_NAMES',
]

#: JointState names of the coarse axes (SPEC section 3).
COARSE_NAMES: tuple[str, str, str] = ('coarse_1', 'coarse_2', 'coarse_3')
_LIMIT_BITS = (P.CoarseStatus.LIMIT_1, P.CoarseStatus.LIMIT_2, P.CoarseStatus.LIMIT_3)


def to_wire(values: ArrayLike, lsb: float, name: str) -> tuple[int, int, int]:
    """Three SI values as i32 wire integers ``round(value / lsb)``.

    Raises
    ------
    InvalidInputError
        A value that is not finite or does not fit i32 (the message names ``name[i]``).
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.shape != (3,):
        raise InvalidInputError(f'{name} needs 3 values, got {v.size}')
    out = []
    for i, x in enumerate(v):
        if not math.isfinite(x):
            raise InvalidInputError(f'{name}[{i}] = {x} is not finite')
        n = int(round(x / lsb))
        if not -(2**31) <= n < 2**31:
            raise InvalidInputError(
                f'{name}[{i}] = {x:g} does not fit the wire format (i32 of {lsb:g})'
            )
        out.append(n)
    return out[0], out[1], out[2]


def from_wire(values: tuple[int, int, int], lsb: float) -> NDArray[np.float64]:
    """Wire integers back to SI: ``n * lsb``."""
    return np.asarray(values, dtype=float) * lsb


# ---------------------------------------------------------------------------------------------- de
@dataclass(frozen=True)
class CoarseDeviceConfig:
    """The emulated board's coarse drives: model parameters, non-idealities, an injected stall.

    ``stall_leg`` (1..3, 0 = none) stops moving from device time ``stall_after_s`` on (plant time
    since the device started: in lockstep a fixed sample, whatever the host's timing).
    """

    parameters_file: str = ''
    nonideal: bool = False
    stall_leg: int = 0
    stall_after_s: float = 0.0

    def __post_init__(self) -> None:
        """Check the stall knobs (InvalidInputError naming the field)."""
        if self.stall_leg not in (0, 1, 2, 3):
            raise InvalidInputError(
                f'coarse stall_leg must be 0 (none) or 1..3, got {self.stall_leg!r}'
            )
        if not (math.isfinite(self.stall_after_s) and self.stall_after_s >= 0):
            raise InvalidInputError(
                f'coarse stall_after_s must be finite and >= 0, got {self.stall_after_s!r}'
            )


class CoarseDrives:
    """The board's three coarse drives (module docstring), stepped by the emulator with its fine
    plant."""

    def __init__(
        self, dt_s: float, config: CoarseDeviceConfig, *, fine_params: object | None = None
    ) -> None:
        from micro_platform_control.dual_stage import actuator_mixing
        from micro_platform_control.kinematics import Geometry

        self.cfg = config
        self.dt_s = float(dt_s)
        axis, _ = load_coarse_parameters(config.parameters_file or None, nonideal=config.nonideal)
        self.params: CoarseAxisParameters = axis
        self.geo = Geometry()
        self.stage = CoarseStage(self.dt_s, axis, initial_m=self.geo.nominal_coarse())
        self.mixing = actuator_mixing(self.geo, fine_params)  # type: ignore[arg-type]
        self._stall_k = int(round(config.stall_after_s / self.dt_s)) if config.stall_leg else None
        self.active = False  # a CMD_COARSE_SET arrived in this session: RSP_COARSE_STATE goes out
        self.enabled = False
        self.limits = P.CoarseStatus.NONE
        self.position_m = self.stage.encoder_m()
        self.velocity_m_s = np.zeros(3)
        self.set_points = 0

    def hold(self) -> None:
        """Hold where the encoders are, velocity 0 (session start, fault, no ENABLE)."""
        self.enabled = False
        self.position_m = self.stage.encoder_m()
        self.velocity_m_s = np.zeros(3)
        self.limits = P.CoarseStatus.NONE

    def new_session(self) -> None:
        """A new session: hold, and send no coarse state until the host sends a coarse
        set-point."""
        self.active = False
        self.hold()

    def stall(self, leg: int, stalled: bool = True) -> None:
        """Test hook: axis ``leg`` (1..3) stalls (does not move whatever it is told) or is free
        again."""
        if leg not in (1, 2, 3):
            raise InvalidInputError(f'coarse leg must be 1..3, got {leg!r}')
        self.stage.stall(leg - 1, stalled)

    def command(self, pay: P.CmdCoarseSet, *, allowed: bool) -> None:
        """Take a set-point; clamp it to the travel. Without ENABLE, or not ``allowed`` (a
        fine-stage fault latched, outputs disabled), hold at the encoders."""
        self.active = True
        self.set_points += 1
        if not (allowed and pay.flags & P.CoarseFlags.ENABLE):
            self.hold()
            return
        pos = from_wire(pay.position_nm, P.COARSE_POSITION_LSB_M)
        vel = from_wire(pay.velocity_nm_s, P.COARSE_VELOCITY_LSB_M_S)
        lo, hi = self.params.travel_min_m, self.params.travel_max_m
        limits = P.CoarseStatus.NONE
        for i in range(3):
            if not lo <= pos[i] <= hi:
                limits |= _LIMIT_BITS[i]
                pos[i] = min(max(pos[i], lo), hi)
                vel[i] = 0.0
        self.enabled = True
        self.position_m, self.velocity_m_s, self.limits = pos, vel, limits

    def step(self, k: int) -> None:
        """One plant sample (k -> k + 1) with the set-point in force; the injected stall starts at
        its time."""
        if (
            self._stall_k is not None
            and k + 1 >= self._stall_k
            and not self.stage.stalled[self.cfg.stall_leg - 1]
        ):
            self.stage.stall(self.cfg.stall_leg - 1)
        self.stage.advance(self.position_m, self.velocity_m_s)

    def true_pose(self, fine_state: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pose of the mechanism, ``FK(M X_f, Y_c)`` (closed form), from the fine plant's state
        vector."""
        from micro_platform_control.kinematics import forward_closed_form

        return forward_closed_form(
            self.mixing @ np.asarray(fine_state)[0::2], self.stage.leg_m(), self.geo
        )

    def state(self, echo_seq: int, dev_time_us: int) -> P.RspCoarseState:
        """RSP_COARSE_STATE of the present sample."""
        status = self.limits | (P.CoarseStatus.ENABLED if self.enabled else P.CoarseStatus.HOLDING)
        return P.RspCoarseState(
            echo_seq,
            dev_time_us,
            to_wire(self.stage.encoder_m(), P.COARSE_POSITION_LSB_M, 'position'),
            to_wire(self.stage.velocity_m_s(), P.COARSE_VELOCITY_LSB_M_S, 'velocity'),
            to_wire(self.position_m, P.COARSE_POSITION_LSB_M, 'setpoint'),
            status,
        )


# ---------------------------------------------------------------------------------------------- ho
@dataclass(frozen=True)
class CoarseReading:
    """One coarse sample as the host sees it (SI)."""

    echo_seq: int
    dev_time_us: int
    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    setpoint_m: NDArray[np.float64]
    status: P.CoarseStatus


@dataclass(frozen=True)
class CoarseVerdict:
    """What became of a coarse command: accepted (possibly clamped) or rejected, with the
    reason."""

    accepted: bool
    reason: str = ''
    clamped: bool = False


class CoarseChannel:
    """The bridge's coarse side (module docstring). Time ``now_s`` is host monotonic seconds.

    Parameters
    ----------
    axis : CoarseAxisParameters
        Travel and drive velocity limit used to clamp commands.
    stale_s : float
        A command older than this is stale: the axes hold at the encoders (velocity 0) until a new
        one.
    """

    def __init__(self, axis: CoarseAxisParameters, *, stale_s: float) -> None:
        if not (math.isfinite(stale_s) and stale_s > 0):
            raise InvalidInputError(f'coarse stale_s must be finite and > 0, got {stale_s!r}')
        self.axis = axis
        self.stale_s = float(stale_s)
        self._cmd: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None
        self._hold: NDArray[np.float64] | None = None
        self.last: CoarseReading | None = None
        self.sent_position_m: NDArray[np.float64] | None = None
        self.accepted = 0
        self.rejected = 0
        self.clamped = 0
        self.stale_holds = 0
        self.readback_mismatches = 0
        self.last_reason = ''

    def command(self, position: ArrayLike, velocity: ArrayLike, now_s: float) -> CoarseVerdict:
        """Offer a coarse command: non-finite -> rejected (the last one stays); outside travel or
        above the drive velocity -> clamped (the position's feedforward set to 0)."""
        pos = np.asarray(position, dtype=float).reshape(-1)
        vel = np.asarray(velocity, dtype=float).reshape(-1)
        for name, v in (('position', pos), ('velocity', vel)):
            if v.shape != (3,):
                return self._reject(f'coarse/position_cmd {name} needs 3 values, got {v.size}')
            bad = [i for i in range(3) if not math.isfinite(v[i])]
            if bad:
                return self._reject(
                    f'coarse/position_cmd {name}[{bad[0]}] = {v[bad[0]]} is not finite'
                )
        lo, hi, vmax = self.axis.travel_min_m, self.axis.travel_max_m, self.axis.velocity_max_m_s
        notes = []
        for i in range(3):
            if not lo <= pos[i] <= hi:
                notes.append(
                    f'position[{i}] = {pos[i] * 1e3:g} mm outside the travel [{lo * 1e3:g}, '
                    f'{hi * 1e3:g}] mm'
                )
                pos[i] = min(max(pos[i], lo), hi)
                vel[i] = 0.0
            if abs(vel[i]) > vmax:
                notes.append(
                    f'velocity[{i}] = {vel[i] * 1e3:g} mm/s above the drive limit {vmax * 1e3:g} '
                    'mm/s'
                )
                vel[i] = math.copysign(vmax, vel[i])
        self._cmd = (pos, vel, float(now_s))
        self._hold = None
        self.accepted += 1
        if notes:
            self.clamped += 1
            self.last_reason = 'clamped: ' + '; '.join(notes)
            return CoarseVerdict(True, self.last_reason, clamped=True)
        return CoarseVerdict(True)

    def _reject(self, reason: str) -> CoarseVerdict:
        self.rejected += 1
        self.last_reason = f'{reason}; holding the last set-point'
        return CoarseVerdict(False, self.last_reason)

    def set_point(self, now_s: float, *, running: bool) -> P.CmdCoarseSet:
        """The CMD_COARSE_SET of this sample. Not ``running`` (bridge faulted or disarmed), no
        command yet, or a stale command: hold at the last reported encoder positions with velocity
        0 (before any reading: no ENABLE, the device holds by itself)."""
        fresh = self._cmd is not None and now_s - self._cmd[2] <= self.stale_s
        if running and fresh:
            assert self._cmd is not None
            pos, vel = self._cmd[0], self._cmd[1]
        else:
            if self._cmd is not None and running and self._hold is None:
                self.stale_holds += 1
            if self._hold is None and self.last is not None:
                self._hold = self.last.position_m.copy()
            if self._hold is None:
                self.sent_position_m = None
                return P.CmdCoarseSet((0, 0, 0), (0, 0, 0), P.CoarseFlags.NONE)
            pos, vel = self._hold, np.zeros(3)
        if not running:
            self._cmd = None  # a fault or a disarm ends the command; a new one is needed
        self.sent_position_m = pos.copy()
        return P.CmdCoarseSet(
            to_wire(pos, P.COARSE_POSITION_LSB_M, 'position'),
            to_wire(vel, P.COARSE_VELOCITY_LSB_M_S, 'velocity'),
            P.CoarseFlags.ENABLE,
        )

    def absorb(self, rsp: P.RspCoarseState, *, sample_seq: int | None) -> CoarseReading | None:
        """Take the device's coarse state; returns it when it belongs to the sample ``sample_seq``
        (the echo of the CMD_SET that produced it), else None. Checks the set-point in force
        against the one sent (one LSB of rounding allowed; a clamp by the device shows in its LIMIT
        bits)."""
        reading = CoarseReading(
            rsp.echo_seq,
            rsp.dev_time_us,
            from_wire(rsp.position_nm, P.COARSE_POSITION_LSB_M),
            from_wire(rsp.velocity_nm_s, P.COARSE_VELOCITY_LSB_M_S),
            from_wire(rsp.setpoint_nm, P.COARSE_POSITION_LSB_M),
            rsp.status,
        )
        self.last = reading
        if sample_seq is None or rsp.echo_seq != sample_seq:
            return None
        if (
            self.sent_position_m is not None
            and rsp.status & P.CoarseStatus.ENABLED
            and not rsp.status & P.COARSE_LIMITS
            and np.max(np.abs(reading.setpoint_m - self.sent_position_m))
            > 1.5 * P.COARSE_POSITION_LSB_M
        ):
            self.readback_mismatches += 1
        return reading

    def cycle(
        self, core: BridgeCore, *, keepalive: bool = False
    ) -> tuple[Sample, CoarseReading | None]:
        """One bridge sample with the coarse axes: CMD_COARSE_SET (not for a keep-alive, which is
        not a sample), then :meth:`BridgeCore.cycle`; returns the sample and the coarse state of
        the same sample (None if it did not arrive). The axes follow commands while the supervisor
        is ARMED or RUNNING, and hold otherwise (fault, disarmed: the same rule that sends the
        voltages to safe)."""
        driver = core.driver
        if not hasattr(driver, 'send_coarse'):
            raise HardwareError(f'driver {driver.name} has no coarse axes (use the link driver)')
        if not keepalive:
            running = core.supervisor.state in (BridgeState.ARMED, BridgeState.RUNNING)
            now = core.clock()
            driver.send_coarse(self.set_point(now, running=running), now_s=now)
        sample = core.cycle(keepalive=keepalive)
        rsp = getattr(driver, 'coarse_state', None)
        if rsp is None or sample.reading is None:
            return sample, None
        before = self.readback_mismatches
        reading = self.absorb(rsp, sample_seq=sample.reading.echo_seq)
        if (
            reading is not None
            and self.readback_mismatches > before
            and self.sent_position_m is not None
        ):
            # what the drives apply is not what was sent: the same response as a DAC read-back
            # mismatch
            core.supervisor.latch(
                Fault.DAC_MISMATCH,
                core.clock(),
                f'coarse set-point read-back {np.round(reading.setpoint_m * 1e3, 6).tolist()} mm '
                f'differs from the one sent {np.round(self.sent_position_m * 1e3, 6).tolist()} mm',
            )
        return sample, reading

    def hold(self, core: BridgeCore) -> None:
        """Send a hold (encoders, velocity 0) now: before the bridge ramps the voltages to safe and
        stops."""
        driver = core.driver
        if core.is_open and hasattr(driver, 'send_coarse'):
            now = core.clock()
            driver.send_coarse(self.set_point(now, running=False), now_s=now)

    def counters(self) -> dict[str, object]:
        """For diagnostics."""
        return {
            'coarse_accepted': self.accepted,
            'coarse_rejected': self.rejected,
            'coarse_clamped': self.clamped,
            'coarse_stale_holds': self.stale_holds,
            'coarse_readback_mismatches': self.readback_mismatches,
            'coarse_last_reason': self.last_reason,
        }
