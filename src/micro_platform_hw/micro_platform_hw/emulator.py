"""Device emulator: the board's firmware state machine in Python, with the plant inside (ROS-free).

What it does per frame (protocol in ``docs/hw_protocol.md``):

- sessions (:class:`~micro_platform_hw.link_session.DeviceSessions`): a HELLO is answered with a
  CHALLENGE; every other frame must belong to the established session and come from its peer, or be
  the first frame of a pending one, carry a valid tag and a sequence number newer than every
  accepted one. Anything else is counted by reason and dropped without reply, and sets the
  BAD_FRAMES status bit of the next reply. A newly established session puts the outputs on the way
  to the safe codes, disables them and opens the configuring state;
- CMD_CONFIG (only in the configuring state, ``watchdog_ms >= 1``, ``slew_codes_per_ms >= 1``) sets
  the device watchdog, the device slew limit and the safe codes; a refused one is answered with
  CONFIG_REFUSED and changes nothing;
- CMD_SET closes the configuring state and feeds the watchdog; with ENABLE, a configuration
  accepted in this session and no latched fault its codes become the DAC goal, otherwise the goal
  is the safe codes; CMD_CLEAR_FAULT clears the latch (an encoder fault only if the encoder is
  healthy again) and disarms the watchdog until the next CMD_SET; every accepted frame is answered
  with RSP_STATE.

Device watchdog: no valid CMD_SET for ``watchdog_ms`` -> latch WATCHDOG, ramp to the safe codes,
ignore set-points until CLEAR_FAULT and a CMD_SET with ENABLE.

Plant: DAC codes -> volts -> :class:`~micro_platform_control.simulation.PlantSimulator` (``dt_s``,
default 1 kHz) -> pose -> :func:`~micro_platform_control.kinematics.scales_from_pose` -> counts
``round(sign * s / resolution_m)`` (default 5 nm per count: a Heidenhain ST 3088, 1 Vpp with a 20
um signal period, interpolated 4096-fold; counters zeroed at the nominal pose). Two stepping modes:

- ``wall`` (default): the plant advances in real time; every :meth:`DeviceEmulator.tick` (and every
  frame) first steps it ``floor((now - t0)/dt) - k`` times with the DAC output held (zero-order
  hold), so host jitter shows up exactly as it would on hardware. Counters are latched at frame
  arrival: they are the plant output at the latest completed sample, stamped ``dev_time_us = k *
  dt``.
- ``lockstep``: every accepted CMD_SET is one sample period of ``dt_s``, independent of wall time
  (hardware in the loop; the watchdog still runs on wall time). With ``lockstep_delay_samples = 0``
  (default) the new codes are applied, held for one period, and the reply carries the counters at
  its end: the answer to u_k is y_(k+1), the simulator's y_k -> u_k -> y_(k+1) exactly, when the
  host sends each command as soon as it has it. With ``lockstep_delay_samples = 1`` the plant first
  steps with the codes held since the previous frame, the counters are latched, then the new codes
  apply: the answer to u_k is y_k, so every command acts one sample later - what a real-time loop
  sampled on a timer gets whenever its pipeline latency is between 0 and one period. A CMD_SET
  flagged KEEPALIVE is not a sample: it feeds the watchdog and is answered, but the lockstep plant
  does not advance and its codes are not applied.

Coarse drives (``EmulatorConfig.coarse``, ``device_emulator --coarse``): the three axes of the
core's coarse model (:class:`~micro_platform_hw.coarse_link.CoarseDrives`) step with every plant
sample, CMD_COARSE_SET sets them (not answered on its own) and RSP_COARSE_STATE goes out just
before each RSP_STATE once the host sent one; the scales then measure the mechanism's pose ``FK(M
X_f, Y_c)``. Faults and new sessions hold them.

The plant starts settled at the safe voltage. Fault injection (:class:`FaultPlan`), all times
relative to the first accepted CMD_SET: dropped commands/replies, delayed, duplicated and corrupted
replies, frozen counters, a disconnect window (nothing received or sent), an encoder error, a
restart (power cycle: sessions, configuration and latch lost, outputs at the power-up safe codes,
new boot id).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.kinematics import scales_from_pose
from micro_platform_control.simulation import PlantSimulator
from micro_platform_hw import protocol as P
from micro_platform_hw.coarse_link import CoarseDeviceConfig, CoarseDrives
from micro_platform_hw.link_crypto import LinkKey
from micro_platform_hw.link_session import DeviceSessions

__all__ = ['EmulatorConfig', 'FaultPlan', 'DeviceEmulator', 'LoopbackTransport']

#: Ramp rate used for the watchdog ramp when no device slew limit is configured (codes per ms = 100
#: V/s).
DEFAULT_TRIP_RAMP_CODES_PER_MS = 655


@dataclass(frozen=True)
class FaultPlan:
    """Fault injection knobs (probabilities per frame; times in s after the first accepted
    CMD_SET)."""

    drop_rx_prob: float = 0.0
    drop_tx_prob: float = 0.0
    corrupt_prob: float = 0.0
    duplicate_prob: float = 0.0
    delay_s: float = 0.0
    delay_jitter_s: float = 0.0
    freeze_at_s: float | None = None
    freeze_for_s: float = math.inf
    disconnect_at_s: float | None = None
    disconnect_for_s: float = math.inf
    encoder_error_at_s: float | None = None
    encoder_error_for_s: float = math.inf
    restart_at_s: float | None = None
    seed: int = 0


@dataclass(frozen=True)
class EmulatorConfig:
    """Emulated board: plant rate, stepping mode, scales, DAC range and defaults before
    CMD_CONFIG."""

    dt_s: float = 0.001
    stepping: Literal['wall', 'lockstep'] = 'wall'
    resolution_m: float = 5e-9
    scale_sign: tuple[int, int, int] = (1, 1, 1)
    v_lo: float = 0.0
    v_hi: float = 10.0
    voltage_bias: float = 5.0
    watchdog_ms: int = 50
    slew_codes_per_ms: int = 0
    safe_code: tuple[int, int, int] = (0, 0, 0)
    settle_steps: int = 300
    lockstep_delay_samples: int = 0
    trace_limit: int = 200_000
    coarse: CoarseDeviceConfig | None = None  # coarse drives on the board (None: fine stage only)
    settle_volts: float | None = (
        None  # the plant starts at rest at these volts (None: the safe code)
    )

    def __post_init__(self) -> None:
        """Check the choices and ranges (InvalidInputError naming the field)."""
        if self.stepping not in ('wall', 'lockstep'):
            raise InvalidInputError(
                f"stepping must be 'wall' or 'lockstep', got {self.stepping!r}"
            )
        if self.lockstep_delay_samples not in (0, 1):
            raise InvalidInputError(
                f'lockstep_delay_samples must be 0 or 1, got {self.lockstep_delay_samples!r}'
            )
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise InvalidInputError(f'dt_s must be finite and > 0, got {self.dt_s!r}')
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise InvalidInputError(
                f'resolution_m must be finite and > 0, got {self.resolution_m!r}'
            )
        if any(s not in (-1, 1) for s in self.scale_sign):
            raise InvalidInputError(
                f'scale_sign entries must be +1 or -1, got {list(self.scale_sign)}'
            )


@dataclass
class EmulatorStats:
    """What the device saw (for tests: limits and slew checked against the frames received)."""

    frames: int = 0
    bad_frames: int = 0
    stale_frames: int = 0  # authenticated, but not newer than the newest accepted (reordered)
    replayed_frames: int = 0  # sequence number already accepted, or behind the replay window
    auth_failures: int = 0  # tag does not verify
    no_session: int = 0  # unknown session id (no handshake, or a session from before a restart)
    wrong_peer: int = 0  # the established session's id from another address
    hellos: int = 0
    sessions: int = 0
    config_refused: int = 0
    restarts: int = 0
    dropped_rx: int = 0
    dropped_tx: int = 0
    corrupted_tx: int = 0
    duplicated_tx: int = 0
    replies: int = 0
    accepted_set: int = 0
    watchdog_trips: int = 0
    clears: int = 0
    min_code: list[int] = field(default_factory=lambda: [P.CODE_MAX] * 3)
    max_code: list[int] = field(default_factory=lambda: [0] * 3)
    max_rate_v_per_s: float = 0.0  # max |dV| / d(host time) between consecutive CMD_SET frames
    max_step_excess_v: float = -math.inf  # max(|dV| - slew * dt_host) seen (needs slew_v_per_s)
    last_code: list[int] = field(
        default_factory=lambda: [-1] * 3
    )  # codes of the last CMD_SET received


class DeviceEmulator:
    """Board state machine; time is passed in (``now_s``, any monotonic clock)."""

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        faults: FaultPlan | None = None,
        *,
        key: LinkKey,
        check_slew_v_per_s: float | None = None,
        now_s: float = 0.0,
    ) -> None:
        self.cfg = config or EmulatorConfig()
        self.sessions = DeviceSessions(key)
        self.faults = faults or FaultPlan()
        self.check_slew_v_per_s = check_slew_v_per_s
        self.rng = random.Random(self.faults.seed)
        self.plant = PlantSimulator(dt_s=self.cfg.dt_s, voltage_bias=self.cfg.voltage_bias)
        self.coarse = (
            CoarseDrives(self.cfg.dt_s, self.cfg.coarse, fine_params=self.plant.params)
            if self.cfg.coarse is not None
            else None
        )
        self.watchdog_ms = int(self.cfg.watchdog_ms)
        self.slew_codes_per_ms = int(self.cfg.slew_codes_per_ms)
        self.safe_code = np.asarray(self.cfg.safe_code, dtype=float)
        self.applied = self.safe_code.copy()  # DAC output now (float codes while ramping)
        self.goal = self.safe_code.copy()
        self.enabled = False
        self.fault_latched = P.DeviceFault.NONE
        self.configured = False  # a CMD_CONFIG was accepted in the present session
        self.configuring = False  # between session start and the first CMD_SET
        self._bad_flag = False
        self._restarted = False
        self._last_set_s: float | None = None
        self._first_set_s: float | None = None
        self._last_applied_s = now_s
        self.k = 0
        self._t0 = now_s
        settle = (
            self._volts()
            if self.cfg.settle_volts is None
            else np.full(3, float(self.cfg.settle_volts))
        )
        for _ in range(
            self.cfg.settle_steps
        ):  # start at rest at the safe voltage (or settle_volts)
            self.plant.advance(settle)
        self._frozen: tuple[tuple[int, int, int], int] | None = None
        self._last_host_set: tuple[int, np.ndarray] | None = None
        self.stats = EmulatorStats()
        self.trace: list[
            tuple[int, tuple[int, int, int], int]
        ] = []  # (host_time_us, codes, flags)

    # ------------------------------------------------------------------ helpers
    def _volts(self) -> np.ndarray:
        return P.codes_to_volts(np.rint(self.applied), v_lo=self.cfg.v_lo, v_hi=self.cfg.v_hi)

    def _since_first(self, now_s: float) -> float | None:
        return None if self._first_set_s is None else now_s - self._first_set_s

    def _window(self, now_s: float, start: float | None, length: float) -> bool:
        rel = self._since_first(now_s)
        return start is not None and rel is not None and start <= rel < start + length

    def disconnected(self, now_s: float) -> bool:
        """True inside the injected disconnect window."""
        return self._window(now_s, self.faults.disconnect_at_s, self.faults.disconnect_for_s)

    def _encoder_bad(self, now_s: float) -> bool:
        return self._window(now_s, self.faults.encoder_error_at_s, self.faults.encoder_error_for_s)

    def _update_applied(self, now_s: float) -> None:
        """Move the DAC output toward its goal (device slew limit, or the trip ramp while
        faulted)."""
        dt_ms = max(0.0, (now_s - self._last_applied_s) * 1e3)
        self._last_applied_s = now_s
        self._slew_by(dt_ms)

    def _slew_by(self, dt_ms: float) -> None:
        rate = self.slew_codes_per_ms
        if rate <= 0 and (self.fault_latched or not self.enabled):
            rate = DEFAULT_TRIP_RAMP_CODES_PER_MS
        if rate <= 0:
            self.applied = self.goal.copy()
        else:
            self.applied = self.applied + np.clip(
                self.goal - self.applied, -rate * dt_ms, rate * dt_ms
            )

    def _step_plant(self) -> None:
        self.plant.advance(self._volts())
        if self.coarse is not None:
            self.coarse.step(self.k)
        self.k += 1

    def _latch_counts(self, now_s: float) -> tuple[tuple[int, int, int], int]:
        if self._window(now_s, self.faults.freeze_at_s, self.faults.freeze_for_s):
            if self._frozen is None:
                self._frozen = self._counts_now()
            return self._frozen
        self._frozen = None
        return self._counts_now()

    def _counts_now(self) -> tuple[tuple[int, int, int], int]:
        pose = self.plant.output()
        if self.coarse is not None:  # the mechanism's pose FK(M X_f, Y_c), noise as configured
            pose = self.coarse.true_pose(self.plant.state) + (pose - self.plant.true_output())
        s = scales_from_pose(pose)
        c = np.rint(np.asarray(self.cfg.scale_sign) * s / self.cfg.resolution_m).astype(np.int64)
        return (int(c[0]), int(c[1]), int(c[2])), int(
            round(self.k * self.cfg.dt_s * 1e6)
        ) & 0xFFFFFFFF

    def _power_cycle(self) -> None:
        """Restart: sessions, configuration and latch lost; outputs at the power-up safe codes at
        once."""
        self.sessions.reboot()
        self.watchdog_ms = int(self.cfg.watchdog_ms)
        self.slew_codes_per_ms = int(self.cfg.slew_codes_per_ms)
        self.safe_code = np.asarray(self.cfg.safe_code, dtype=float)
        self.applied = self.safe_code.copy()
        self.goal = self.safe_code.copy()
        self.enabled = False
        self.fault_latched = P.DeviceFault.NONE
        self.configured = self.configuring = False
        self._last_set_s = None
        if self.coarse is not None:
            self.coarse.new_session()
        self.stats.restarts += 1

    def _start_session(self) -> None:
        """A new session: outputs disabled (ramping to safe), unconfigured, configuring; watchdog
        disarmed."""
        self.enabled = False
        self.goal = self.safe_code.copy()
        self.configured = False
        self.configuring = True
        self._last_set_s = None
        if self.coarse is not None:
            self.coarse.new_session()
        self.stats.sessions += 1

    def _config_acceptable(self, pay: P.CmdConfig) -> bool:
        return self.configuring and pay.watchdog_ms >= 1 and pay.slew_codes_per_ms >= 1

    def _trip(self, fault: P.DeviceFault) -> None:
        if not (self.fault_latched & fault) and fault is P.DeviceFault.WATCHDOG:
            self.stats.watchdog_trips += 1
        self.fault_latched |= fault
        self.enabled = False
        self.goal = self.safe_code.copy()
        if self.coarse is not None:
            self.coarse.hold()

    # ------------------------------------------------------------------ time
    def tick(self, now_s: float) -> None:
        """(Wall mode) advance the plant to ``now_s`` with the output held, then run the watchdog.

        The watchdog is checked after the plant catch-up, so a trip takes effect at the tick that
        sees it (the emulator process ticks at least once per plant sample).
        """
        if self.cfg.stepping == 'wall':
            target_k = int(math.floor((now_s - self._t0) / self.cfg.dt_s))
            n = target_k - self.k
            if n > 5000:  # a stall (suspended process): skip time, keep state
                self.k = target_k - 5000
                n = 5000
            for _ in range(max(0, n)):
                self._update_applied(self._t0 + (self.k + 1) * self.cfg.dt_s)
                self._step_plant()
            self._update_applied(max(now_s, self._last_applied_s))
        elif (
            self.fault_latched or not self.enabled
        ):  # lockstep: only the trip ramp runs on wall time
            self._update_applied(max(now_s, self._last_applied_s))
        else:
            self._last_applied_s = max(now_s, self._last_applied_s)
        if (
            self._last_set_s is not None
            and self.watchdog_ms > 0
            and (now_s - self._last_set_s) * 1e3 > self.watchdog_ms
            and not (self.fault_latched & P.DeviceFault.WATCHDOG)
        ):
            self._trip(P.DeviceFault.WATCHDOG)
        if self._encoder_bad(now_s):
            self._trip(P.DeviceFault.ENCODER)
        if (
            not self._restarted
            and self.faults.restart_at_s is not None
            and (rel := self._since_first(now_s)) is not None
            and rel >= self.faults.restart_at_s
        ):
            self._restarted = True
            self._power_cycle()

    # ------------------------------------------------------------------ frames
    def handle_frame(
        self, data: bytes, now_s: float, peer: object = 'local'
    ) -> list[tuple[float, bytes]]:
        """Process one frame received from ``peer`` (its address); returns the replies as (due
        time, bytes)."""
        self.tick(now_s)
        if self.disconnected(now_s):
            return []
        if self.faults.drop_rx_prob and self.rng.random() < self.faults.drop_rx_prob:
            self.stats.dropped_rx += 1
            return []
        self.stats.frames += 1
        got = self.sessions.receive(data, peer)  # type: ignore[arg-type]
        if got.verdict == 'hello':
            self.stats.hellos += 1
            assert got.reply is not None
            return self._outgoing(got.reply, now_s)
        if got.verdict != 'ok':
            self._count_drop(got.verdict)
            return []
        if got.new_session:
            self._start_session()
        msg = got.message
        assert msg is not None
        hdr = msg.header
        pay = msg.payload
        latched: tuple[tuple[int, int, int], int] | None = None
        refused = False
        if isinstance(
            pay, P.CmdCoarseSet
        ):  # not answered on its own (coarse_link module docstring)
            if self.coarse is None:
                self._count_drop('malformed')  # a board without coarse drives
            else:
                self.coarse.command(pay, allowed=self.configured and not self.fault_latched)
            return []
        if isinstance(pay, P.CmdConfig):
            if self._config_acceptable(pay):
                self.watchdog_ms = pay.watchdog_ms
                self.slew_codes_per_ms = pay.slew_codes_per_ms
                self.safe_code = np.asarray(pay.safe_code, dtype=float)
                if not self.enabled:
                    self.goal = self.safe_code.copy()
                self.configured = True
            else:
                refused = True
                self.stats.config_refused += 1
        elif isinstance(pay, P.CmdClearFault):
            keep = P.DeviceFault.ENCODER if self._encoder_bad(now_s) else P.DeviceFault.NONE
            self.fault_latched = P.DeviceFault(
                self.fault_latched & ~pay.fault_mask | (self.fault_latched & keep)
            )
            if not self.fault_latched & P.DeviceFault.WATCHDOG:
                self._last_set_s = None  # the watchdog restarts with the next set-point
            self.stats.clears += 1
        elif isinstance(pay, P.CmdSet):
            self.configuring = False
            lockstep = self.cfg.stepping == 'lockstep' and not (pay.flags & P.CmdFlags.KEEPALIVE)
            if lockstep and self.cfg.lockstep_delay_samples == 1:
                self._step_plant()  # the previous output held over [k - 1, k)
                latched = self._latch_counts(
                    now_s
                )  # counters at sample k, before the new codes act
            self._record_set(hdr.host_time_us, pay)
            self._last_set_s = now_s
            if self._first_set_s is None:
                self._first_set_s = now_s
            if (pay.flags & P.CmdFlags.ENABLE) and not self.fault_latched and self.configured:
                self.enabled = True
                self.goal = np.asarray(pay.dac, dtype=float)
            else:
                self.enabled = False
                self.goal = self.safe_code.copy()
            if lockstep:
                self._slew_by(self.cfg.dt_s * 1e3)  # new codes, held over [k, k + 1)
                if self.cfg.lockstep_delay_samples == 0:
                    self._step_plant()
                    latched = self._latch_counts(
                        now_s
                    )  # counters at k + 1: the answer to these codes
            elif self.cfg.stepping != 'lockstep':
                self._update_applied(now_s)
        counts, dev_time = latched if latched is not None else self._latch_counts(now_s)
        status = P.Status.NONE
        if self.enabled:
            status |= P.Status.ENABLED
        if self.fault_latched & P.DeviceFault.WATCHDOG:
            status |= P.Status.WATCHDOG_TRIPPED
        if self._bad_flag:
            status |= P.Status.BAD_FRAMES
            self._bad_flag = False
        if self._encoder_bad(now_s):
            status |= P.Status.ENCODER_ERROR_1
        if np.any(np.rint(self.applied) != self.goal):
            status |= P.Status.SLEW_LIMITED
        if self.configured:
            status |= P.Status.CONFIGURED
        if refused:
            status |= P.Status.CONFIG_REFUSED
        rsp = P.RspState(
            hdr.seq,
            dev_time,
            counts,
            tuple(int(c) for c in np.rint(self.applied)),  # type: ignore[arg-type]
            status,
            self.fault_latched,
        )
        out = []
        if self.coarse is not None and self.coarse.active and isinstance(pay, P.CmdSet):
            out = self._outgoing(
                self.sessions.seal(
                    self.coarse.state(hdr.seq, dev_time), host_time_us=hdr.host_time_us
                ),
                now_s,
            )
        return out + self._outgoing(self.sessions.seal(rsp, host_time_us=hdr.host_time_us), now_s)

    def _count_drop(self, verdict: str) -> None:
        st = self.stats
        self._bad_flag = True
        if verdict in ('late',):
            st.stale_frames += 1
        elif verdict in ('replay', 'old'):
            st.replayed_frames += 1
        elif verdict == 'tag':
            st.auth_failures += 1
        elif verdict == 'no_session':
            st.no_session += 1
        elif verdict == 'wrong_peer':
            st.wrong_peer += 1
        else:
            st.bad_frames += 1

    def _outgoing(self, frame: bytes, now_s: float) -> list[tuple[float, bytes]]:
        f = self.faults
        if f.drop_tx_prob and self.rng.random() < f.drop_tx_prob:
            self.stats.dropped_tx += 1
            return []
        if f.corrupt_prob and self.rng.random() < f.corrupt_prob:
            b = bytearray(frame)
            b[self.rng.randrange(len(b))] ^= 1 << self.rng.randrange(8)
            frame = bytes(b)
            self.stats.corrupted_tx += 1
        due = (
            now_s + f.delay_s + (self.rng.random() * f.delay_jitter_s if f.delay_jitter_s else 0.0)
        )
        out = [(due, frame)]
        if f.duplicate_prob and self.rng.random() < f.duplicate_prob:
            out.append((due, frame))
            self.stats.duplicated_tx += 1
        self.stats.replies += 1
        return out

    def _record_set(self, host_time_us: int, pay: P.CmdSet) -> None:
        st = self.stats
        st.accepted_set += 1
        codes = np.asarray(pay.dac, dtype=np.int64)
        st.last_code = [int(c) for c in pay.dac]
        for i in range(3):
            st.min_code[i] = min(st.min_code[i], int(codes[i]))
            st.max_code[i] = max(st.max_code[i], int(codes[i]))
        if len(self.trace) < self.cfg.trace_limit:
            self.trace.append((host_time_us, pay.dac, int(pay.flags)))
        volts = P.codes_to_volts(codes, v_lo=self.cfg.v_lo, v_hi=self.cfg.v_hi)
        if self._last_host_set is not None:
            t_prev, v_prev = self._last_host_set
            dt = P.u32_delta(host_time_us, t_prev) * 1e-6
            dv = float(np.max(np.abs(volts - v_prev)))
            if dt > 0:
                st.max_rate_v_per_s = max(st.max_rate_v_per_s, dv / dt)
            if self.check_slew_v_per_s is not None:
                st.max_step_excess_v = max(
                    st.max_step_excess_v, dv - self.check_slew_v_per_s * max(dt, 0.0)
                )
        self._last_host_set = (host_time_us, volts)

    def stats_dict(self) -> dict[str, object]:
        """Stats as plain JSON-able values, plus the volts range seen."""
        st = self.stats
        d = dict(st.__dict__)
        d['min_volts'] = [
            float(v) for v in P.codes_to_volts(st.min_code, v_lo=self.cfg.v_lo, v_hi=self.cfg.v_hi)
        ]
        d['max_volts'] = [
            float(v) for v in P.codes_to_volts(st.max_code, v_lo=self.cfg.v_lo, v_hi=self.cfg.v_hi)
        ]
        d['fault_latched'] = int(self.fault_latched)
        d['plant_steps'] = self.k
        d['applied_code'] = [int(c) for c in np.rint(self.applied)]
        d['config'] = {
            'watchdog_ms': self.watchdog_ms,
            'slew_codes_per_ms': self.slew_codes_per_ms,
            'safe_code': [int(c) for c in self.safe_code],
        }
        d['boot_id'] = self.sessions.boot_id
        if self.coarse is not None:
            d['coarse'] = {
                'set_points': self.coarse.set_points,
                'stalled': list(self.coarse.stage.stalled),
                'encoder_m': [float(v) for v in self.coarse.stage.encoder_m()],
            }
        return d


class LoopbackTransport:
    """In-process transport for :class:`~micro_platform_hw.drivers.link.LinkDriver`: frames go
    straight to a :class:`DeviceEmulator` (same bytes, same protocol, no sockets). ``clock`` is
    shared with the host so that tests can drive time; a reply is delivered once ``clock() >=
    due``.
    """

    def __init__(self, emulator: DeviceEmulator, clock: Callable[[], float]) -> None:
        self.emulator = emulator
        self.clock = clock
        self._queue: list[tuple[float, bytes]] = []

    def open(self) -> None:
        """Nothing to open."""

    def send(self, frame: bytes) -> None:
        """Hand the frame to the emulator and queue its replies."""
        self._queue.extend(self.emulator.handle_frame(frame, self.clock()))

    def recv_frames(self, timeout_s: float) -> list[bytes]:  # noqa: ARG002 (time is the caller's)
        """Replies that are due now."""
        now = self.clock()
        due = [f for t, f in self._queue if t <= now]
        self._queue = [(t, f) for t, f in self._queue if t > now]
        return due

    def close(self) -> None:
        """Nothing to close."""

    def describe(self) -> str:
        """Name."""
        return 'loopback://emulator'
