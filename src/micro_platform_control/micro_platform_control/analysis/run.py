"""One recorded run as plain arrays: pose, pose commands and voltages from a bag, in SI and
seconds.

Topics (SPEC section 3/6, full names under a namespace, default ``/platform``): ``pose_cmd`` and
``pose`` (geometry_msgs/msg/PoseStamped), ``fine/voltage_cmd``
(micro_platform_interfaces/msg/VoltageCommand, [V1, V2, V3] with the stamp of the sample it
answers; bags of the earlier contract hold std_msgs/msg/Float64MultiArray there, without a header,
and still load), and for dual-stage runs ``move_cmd`` (geometry_msgs/msg/PoseStamped: each accepted
move_to goal's target, published by the coordinator; :mod:`analysis.moves`).

Timing:

* pose sample time = ``header.stamp`` (the scale sample time); a message with a zero stamp falls
  back to its MCAP log time, except the first one when the next is stamped within 1 s of 0 (a clock
  that starts at 0, like the lockstep simulator's: its sample 0 is stamped 0);
* command time of a pose_cmd: ``t_cmd = max(header.stamp, log time)`` (a command stamped ahead
  takes effect at its stamp; a hand-sent command with stamp 0 takes effect when it was logged);
* pose samples that repeat a stamp already seen (a sample the lockstep simulator re-sent at
  start-up) are the same sample: the first is kept;
* voltage command time = ``header.stamp``, the stamp of the sample it answers (``volts_stamped`` is
  True), repeats of a stamp dropped like the pose's; an old-format Float64MultiArray command has no
  header, so its time is the MCAP log time (``volts_stamped`` False; sysid then pairs by sequence
  or log time).

Times are returned in seconds relative to ``t0_ns``, the earliest pose or command time, so that a
wall-clock epoch does not eat the float resolution.

Rotation: the pose's orientation is a rotation alpha about x, q = (sin(alpha/2), 0, 0,
cos(alpha/2)). Any sign or normalisation is accepted: ``alpha = 2 atan2(qx, qw)`` wrapped to (-pi,
pi]. A quaternion whose y/z part is significant (``|q_yz| > 1e-6 |q|``, i.e. a rotation of more
than ~2 urad about another axis), or of zero norm, is skipped with a warning.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.decode import (
    FLOAT64_MULTIARRAY_TYPE,
    POSE_STAMPED_TYPE,
    VOLTAGE_COMMAND_TYPE,
    concatenate_fields,
    decode_float64_multiarray,
    decode_pose_stamped,
    decode_voltage_command,
    normalise_type_name,
)
from micro_platform_control.bag.reader import Decoder, RawTopic, read_raw_bag
from micro_platform_control.errors import BagError
from micro_platform_control.realtime.timing import TIMING_FIELDS, TIMING_TOPIC

__all__ = [
    'RunData',
    'PoseRows',
    'pose_rows',
    'load_run',
    'alpha_from_quaternion',
    'detect_namespace',
    'RUN_METADATA_NAME',
    'QUATERNION_OFF_AXIS_TOL',
]

#: Name of our recorder's MCAP metadata record (holds ``controller`` and other run facts).
RUN_METADATA_NAME = 'micro_platform_run'
#: Largest accepted |(qy, qz)| / |q| for a rotation about x.
QUATERNION_OFF_AXIS_TOL = 1e-6


@dataclass
class RunData:
    """One run's signals.

    Attributes
    ----------
    bag : str
        Label of the bag (directory name or file stem).
    path : Path
        The .mcap file.
    controller : str or None
        ``controller`` from the ``micro_platform_run`` metadata record, if present.
    namespace : str
        Topic namespace used (``/platform`` by default).
    t0_ns : int
        Time origin (ns) of every ``*_s`` array.
    pose_t_s : ndarray, shape (n,)
        Pose sample times (s), increasing.
    pose : ndarray, shape (n, 3)
        Measured (x m, y m, alpha rad).
    cmd_t_s : ndarray, shape (m,)
        Command times t_cmd (s), non-decreasing (stable order of equal times kept).
    cmd : ndarray, shape (m, 3)
        Commanded (x, y, alpha).
    volts_t_s : ndarray, shape (k,)
        Voltage command times (s): the answered sample's stamp (``volts_stamped``), else the log
        time; empty when the topic is absent.
    volts : ndarray, shape (k, 3)
        V1..V3 (V).
    volts_stamped : bool
        The commands carry the stamp of the sample they answer (VoltageCommand), so ``volts_t_s``
        equals the ``pose_t_s`` of that sample exactly.
    move_t_s : ndarray, shape (j,)
        Command times of the dual-stage moves on ``move_cmd`` (s), same rule as ``cmd_t_s``; empty
        without.
    move : ndarray, shape (j, 3)
        Move targets (x, y, alpha).
    truncated : bool
        The bag was cut short (everything before the cut was read).
    warnings : list of str
    dropped_messages : int
        Pose and voltage messages that were recorded but are not in the arrays (damaged chunks,
        malformed, non-finite or invalid messages): if 0, the arrays hold every recorded message of
        those topics, so a cut-short bag lost only its end.
    realtime : dict or None
        The real-time inner loop's timing from the last ``realtime/timing`` message (rate_hz,
        samples, deadline_misses, skipped_samples, period_jitter_p99_s, max_late_s); None if the
        bag has none.
    """

    bag: str
    path: Path
    controller: str | None
    namespace: str
    t0_ns: int
    pose_t_s: NDArray[np.float64]
    pose: NDArray[np.float64]
    cmd_t_s: NDArray[np.float64]
    cmd: NDArray[np.float64]
    volts_t_s: NDArray[np.float64]
    volts: NDArray[np.float64]
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)
    dropped_messages: int = 0
    realtime: dict[str, float | int] | None = None
    volts_stamped: bool = False
    move_t_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    move: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def sample_period_s(self) -> float:
        """Median spacing of the pose samples (s); NaN with fewer than two samples."""
        if self.pose_t_s.size < 2:
            return float('nan')
        return float(np.median(np.diff(self.pose_t_s)))


def alpha_from_quaternion(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Rotation about x from quaternions (x, y, z, w): ``alpha = 2 atan2(qx, qw)`` wrapped to (-pi,
    pi].

    Returns
    -------
    alpha : ndarray, shape (n,)
    valid : ndarray of bool, shape (n,)
        False for a zero-norm quaternion or one with a significant y/z part (see module docstring).
    """
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    off_axis = np.hypot(q[:, 1], q[:, 2])
    valid = np.isfinite(norm) & (norm > 0) & (off_axis <= QUATERNION_OFF_AXIS_TOL * norm)
    alpha = 2.0 * np.arctan2(q[:, 0], q[:, 3])
    alpha = np.pi - np.mod(np.pi - alpha, 2.0 * np.pi)  # wrap to (-pi, pi]
    return alpha, valid


def detect_namespace(channel_types: dict[str, str], *, namespace: str | None = None) -> str:
    """The namespace to read: the given one, else ``/platform`` if present, else the single
    ``*/pose_cmd``.

    Raises
    ------
    BagError
        If no namespace has a ``pose_cmd`` topic, or several do and none was chosen.
    """
    if namespace is not None:
        return '/' + namespace.strip('/') if namespace.strip('/') else ''
    if '/platform/pose_cmd' in channel_types or '/platform/move_cmd' in channel_types:
        return '/platform'
    found = sorted(
        {t.rsplit('/', 1)[0] for t in channel_types if t.endswith(('/pose_cmd', '/move_cmd'))}
    )
    if len(found) == 1:
        return found[0]
    if not found:
        listing = ', '.join(sorted(channel_types)) or '(none)'
        raise BagError(
            f'no pose_cmd topic in the bag (topics: {listing}); is this a platform run?'
        )
    raise BagError(
        f'several pose_cmd topics ({", ".join(f + "/pose_cmd" for f in found)}); choose one with '
        '--namespace'
    )


@dataclass(frozen=True)
class PoseRows:
    """Valid pose messages reduced to what analysis keeps (40 bytes per message, built chunk by
    chunk).

    Attributes
    ----------
    stamp_ns, log_time_ns : ndarray of int64
    pose : ndarray, shape (n, 3)
        (x m, y m, alpha rad), alpha from the quaternion (:func:`alpha_from_quaternion`).
    skipped, bad_rotation, non_finite : int
        Messages left out: malformed, orientation not a rotation about x, non-finite values.
    """

    stamp_ns: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    pose: NDArray[np.float64]
    skipped: int = 0
    bad_rotation: int = 0
    non_finite: int = 0
    concatenate = classmethod(concatenate_fields)

    @property
    def dropped(self) -> int:
        """Every message left out."""
        return self.skipped + self.bad_rotation + self.non_finite

    def warn(self, what: str, warnings: list[str]) -> None:
        """One warning line per kind of message left out."""
        if self.skipped:
            warnings.append(
                f'{what}: skipped {self.skipped} malformed message(s) (payload does not fit the '
                'type)'
            )
        if self.bad_rotation:
            warnings.append(
                f'{what}: skipped {self.bad_rotation} message(s) whose orientation is not a '
                'rotation '
                'about x (zero quaternion or significant y/z component)'
            )
        if self.non_finite:
            warnings.append(f'{what}: skipped {self.non_finite} message(s) with non-finite values')


def pose_rows(raw: RawTopic) -> PoseRows:
    """Decode PoseStamped messages (:func:`~micro_platform_control.bag.decode.decode_pose_stamped`)
    and keep the valid ones as (x, y, alpha) (module docstring, rotation)."""
    arr = decode_pose_stamped(raw)
    alpha, valid = alpha_from_quaternion(arr.orientation)
    finite = np.all(np.isfinite(arr.position[:, :2]), axis=1) & np.isfinite(alpha)
    keep = valid & finite
    pose = np.column_stack([arr.position[keep, 0], arr.position[keep, 1], alpha[keep]])
    return PoseRows(
        arr.stamp_ns[keep],
        arr.log_time_ns[keep],
        pose,
        skipped=arr.skipped,
        bad_rotation=int(np.sum(~valid)),
        non_finite=int(np.sum(valid & ~finite)),
    )


def _is_run_topic(topic: str) -> bool:
    """The topics analysis decodes (in any namespace); the rest (scales, diagnostics) is not
    copied."""
    return topic.endswith(
        ('/pose_cmd', '/pose', '/fine/voltage_cmd', '/move_cmd', '/' + TIMING_TOPIC)
    )


def _run_decoder(topic: str, schema_name: str) -> Decoder | None:
    """The streaming decoder of a run topic of the expected type; None keeps it raw (a wrong type
    is then reported by :func:`load_run` only if that topic is the one analysed)."""
    name = normalise_type_name(schema_name)
    if topic.endswith('/fine/voltage_cmd'):
        if name == VOLTAGE_COMMAND_TYPE:
            return decode_voltage_command
        if name == FLOAT64_MULTIARRAY_TYPE:
            return partial(decode_float64_multiarray, width=3)
        return None
    return pose_rows if name == POSE_STAMPED_TYPE else None


def _decoded(raw: Any, topic: str, decoder: Decoder) -> Any:
    """The decoded arrays of ``topic``: streamed by the reader, or decoded now (raises on a wrong
    type)."""
    if topic in raw.decoded:
        return raw.decoded[topic]
    return decoder(raw.topics[topic])


def _skipped(arr: object, topic: str, warnings: list[str]) -> None:
    skipped = int(getattr(arr, 'skipped', 0))
    if skipped:
        warnings.append(
            f'{topic}: skipped {skipped} malformed message(s) (payload does not fit the type)'
        )


def load_run(
    path: str | Path,
    *,
    namespace: str | None = None,
    need_volts: bool = False,
    progress: bool | None = None,
) -> RunData:
    """Read a bag into :class:`RunData`.

    Parameters
    ----------
    path : str or Path
        Bag directory or .mcap file.
    namespace : str, optional, keyword-only
        Topic namespace; default ``/platform`` or the only ``*/pose_cmd`` (see
        :func:`detect_namespace`).
    need_volts : bool, keyword-only
        Raise if ``fine/voltage_cmd`` is missing (replay, sysid) instead of returning no voltages.
    progress : bool, optional, keyword-only
        Progress bar override (default: automatic, see :func:`read_raw_bag`).

    Raises
    ------
    BagError
        Missing topics (named), wrong message types, empty topics, unreadable file.
    """
    ns_given = namespace
    raw = read_raw_bag(path, progress=progress, topics=_is_run_topic, decoders=_run_decoder)
    warnings = list(raw.warnings)
    if not raw.channel_types:
        raise BagError(f'{raw.path}: the bag holds no topics (empty bag)')
    pose_topic_needed = ns_given is None and not any(
        t.endswith(('/pose_cmd', '/move_cmd')) for t in raw.channel_types
    )
    if need_volts and pose_topic_needed:
        # replay/sysid bags need not have pose_cmd: find the namespace from */pose instead
        found = sorted(t[: -len('/pose')] for t in raw.channel_types if t.endswith('/pose'))
        if '/platform/pose' in raw.channel_types:
            ns = '/platform'
        elif len(found) == 1:
            ns = found[0]
        else:
            ns = detect_namespace(raw.channel_types)
    else:
        ns = detect_namespace(raw.channel_types, namespace=ns_given)
    topics = {
        'pose_cmd': f'{ns}/pose_cmd',
        'pose': f'{ns}/pose',
        'volts': f'{ns}/fine/voltage_cmd',
        'move_cmd': f'{ns}/move_cmd',
    }
    # a dual-stage move run may have moves (move_cmd) and no pose_cmd step
    commands = [] if raw.has_topic(topics['move_cmd']) else ['pose_cmd']
    required = ['pose'] + (['volts'] if need_volts else commands)
    missing = [topics[k] for k in required if not raw.has_topic(topics[k])]
    if missing:
        raise BagError(_missing_topics_message(raw.path, missing, raw.channel_types))
    controller = raw.metadata.get(RUN_METADATA_NAME, {}).get('controller') or None

    rows = _decoded(raw, topics['pose'], pose_rows)
    rows.warn(topics['pose'], warnings)
    stamp, pose, log_ns = rows.stamp_ns, rows.pose, rows.log_time_ns
    dropped = (
        raw.lost_messages.get(topics['pose'], 0)
        + raw.lost_messages.get(topics['volts'], 0)
        + rows.dropped
    )
    keep_zero = np.zeros(stamp.size, bool)
    if stamp.size >= 2 and stamp[0] == 0 and 0 < stamp[1] <= 1_000_000_000:
        keep_zero[0] = True  # sample 0 of a clock starting at 0 (lockstep), not a missing stamp
    pose_ns = np.where((stamp > 0) | keep_zero, stamp, log_ns)
    if pose_ns.size == 0:
        raise BagError(f'{raw.path}: topic {topics["pose"]} has no usable messages')

    cmd_ns = np.zeros(0, np.int64)
    cmd = np.zeros((0, 3))
    if raw.has_topic(topics['pose_cmd']):
        cmd_rows = _decoded(raw, topics['pose_cmd'], pose_rows)
        cmd_rows.warn(topics['pose_cmd'], warnings)
        cstamp, cmd, clog = cmd_rows.stamp_ns, cmd_rows.pose, cmd_rows.log_time_ns
        cmd_ns = np.maximum(cstamp, clog)
        order = np.argsort(cmd_ns, kind='stable')
        cmd_ns, cmd = cmd_ns[order], cmd[order]

    move_ns = np.zeros(0, np.int64)
    move = np.zeros((0, 3))
    if raw.has_topic(topics['move_cmd']):
        move_rows = _decoded(raw, topics['move_cmd'], pose_rows)
        move_rows.warn(topics['move_cmd'], warnings)
        mstamp, move, mlog = move_rows.stamp_ns, move_rows.pose, move_rows.log_time_ns
        # the coordinator stamps each move with the sample it starts at (the graph clock): that
        # stamp is the move's time; the log time only stands in for an unstamped message (a
        # recorder that lags the clock in lockstep logs it late: seen 12 ms late in a HIL run,
        # which moved the window of the move before)
        move_ns = np.where(mstamp > 0, mstamp, mlog)
        order = np.argsort(move_ns, kind='stable')
        move_ns, move = move_ns[order], move[order]

    volts_ns = np.zeros(0, np.int64)
    volts = np.zeros((0, 3))
    stamped = False
    if raw.has_topic(topics['volts']):
        if normalise_type_name(raw.channel_types.get(topics['volts'], '')) == VOLTAGE_COMMAND_TYPE:
            stamped = True
            carr = _decoded(raw, topics['volts'], decode_voltage_command)
            v_ns, v_vals = carr.stamp_ns, carr.volts
        else:  # a bag of the earlier contract: header-less Float64MultiArray, timed by log time
            varr = _decoded(raw, topics['volts'], partial(decode_float64_multiarray, width=3))
            if varr.dropped:
                warnings.append(
                    f'{topics["volts"]}: skipped {varr.dropped} message(s) that do not hold 3 '
                    'values'
                )
            v_ns, v_vals = varr.log_time_ns, varr.values
            carr = varr
        _skipped(carr, topics['volts'], warnings)
        finite = np.all(np.isfinite(v_vals), axis=1)
        dropped += int(carr.skipped) + int(getattr(carr, 'dropped', 0)) + int(np.sum(~finite))
        if not np.all(finite):
            warnings.append(
                f'{topics["volts"]}: skipped {int(np.sum(~finite))} non-finite message(s)'
            )
        order = np.argsort(v_ns[finite], kind='stable')
        volts_ns = v_ns[finite][order]
        volts = v_vals[finite][order]
        if stamped:
            volts_ns, volts = _first_of_each_stamp(volts_ns, volts)
    elif need_volts:  # pragma: no cover - handled by `missing` above
        raise BagError(f'{raw.path}: missing topic {topics["volts"]}')

    order = np.argsort(pose_ns, kind='stable')
    pose_ns, pose = _first_of_each_stamp(pose_ns[order], pose[order])
    t0 = int(
        min(
            pose_ns[0],
            cmd_ns[0] if cmd_ns.size else pose_ns[0],
            move_ns[0] if move_ns.size else pose_ns[0],
        )
    )
    if volts_ns.size and need_volts:
        t0 = min(t0, int(volts_ns[0]))

    def rel(ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return (ns - t0).astype(float) * 1e-9

    realtime = None
    timing_topic = f'{ns}/{TIMING_TOPIC}'
    if timing_topic in raw.topics or timing_topic in getattr(raw, 'decoded', {}):
        tarr = _decoded(
            raw, timing_topic, partial(decode_float64_multiarray, width=len(TIMING_FIELDS))
        )
        if tarr.values.shape[0]:
            last = tarr.values[-1]  # the loop's totals at the last report
            realtime = {
                k: (int(v) if k in ('samples', 'deadline_misses', 'skipped_samples') else float(v))
                for k, v in zip(TIMING_FIELDS, last)
            }
    return RunData(
        bag=raw.label,
        path=raw.path,
        controller=controller,
        namespace=ns,
        t0_ns=t0,
        pose_t_s=rel(pose_ns),
        pose=pose,
        cmd_t_s=rel(cmd_ns),
        cmd=cmd,
        volts_t_s=rel(volts_ns),
        volts=volts,
        truncated=raw.truncated,
        warnings=warnings,
        dropped_messages=dropped,
        volts_stamped=stamped,
        realtime=realtime,
        move_t_s=rel(move_ns),
        move=move,
    )


def _first_of_each_stamp(
    t_ns: NDArray[np.int64], values: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Keep the first of the messages that share a time (sorted input): a re-sent sample is the
    same sample."""
    if t_ns.size < 2:
        return t_ns, values
    keep = np.concatenate([[True], np.diff(t_ns) != 0])
    return t_ns[keep], values[keep]


def _missing_topics_message(
    path: Path, missing: list[str], channel_types: Mapping[str, str]
) -> str:
    """The error for required topics without messages: absent, or present but never written to.

    A topic whose channel is in the bag but holds no message is named as such: a recorder that
    subscribed too late for a one-message command (``ros2 topic pub --once`` before the recorder's
    subscription was matched) leaves exactly that.
    """
    empty = [t for t in missing if t in channel_types]
    absent = [t for t in missing if t not in channel_types]
    listing = ', '.join(sorted(channel_types)) or '(none)'
    parts = []
    if absent:
        parts.append(f'missing topic(s) {", ".join(absent)} (the bag has: {listing})')
    if empty:
        parts.append(
            f'no message on {", ".join(empty)} (the channel is there but empty: was it '
            'recorded before its publisher sent? `ros2 topic pub --once -w 2` waits for two '
            'subscribers, the controller and the recorder)'
        )
    return f'{path}: ' + '; '.join(parts)
