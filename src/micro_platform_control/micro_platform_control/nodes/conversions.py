"""Message conversions and QoS profiles shared by the nodes (SPEC sections 2-3;
docs/interfaces.md).

Conventions (SI): a 3-DOF pose ``(x, y, alpha)`` (m, m, rad) maps to ``geometry_msgs/Pose`` as
position ``(x, y, 0)`` and the rotation alpha about the x axis, quaternion ``(sin(alpha/2), 0, 0,
cos(alpha/2))``. Scale readings travel in ``sensor_msgs/JointState`` (names ``scale_1..3``,
position in m), voltage commands in ``micro_platform_interfaces/VoltageCommand`` (``volts = [V1,
V2, V3]``, absolute volts; ``header.stamp`` = the stamp of the scales sample the command answers).
Times are ``builtin_interfaces/Time`` on the graph clock; :func:`stamp_to_ns` / :func:`ns_to_stamp`
convert exactly (integer nanoseconds).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped
from numpy.typing import ArrayLike, NDArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from micro_platform_interfaces.msg import VoltageCommand
from sensor_msgs.msg import JointState

from micro_platform_control.errors import InvalidInputError

__all__ = [
    'keep_last',
    'NAMESPACE',
    'FRAME_BASE',
    'SCALE_NAMES',
    'CONTROL_QOS',
    'CONTROL_PUB_QOS',
    'COMMAND_QOS',
    'COMMAND_SUB_QOS',
    'DIAGNOSTICS_QOS',
    'CLOCK_QOS',
    'stamp_to_ns',
    'ns_to_stamp',
    'pose_to_msg',
    'pose_from_msg',
    'pose_stamped',
    'scales_msg',
    'scales_from_msg',
    'voltage_msg',
    'volts_from_msg',
]

#: Default namespace of every node (SPEC section 3); ``-r __ns:=...`` overrides it.
NAMESPACE = '/platform'
#: Fixed frame of every pose (SPEC section 2).
FRAME_BASE = 'platform_base'
#: JointState names of the three linear scales.
SCALE_NAMES: tuple[str, str, str] = ('scale_1', 'scale_2', 'scale_3')


def keep_last(
    depth: int, reliability: ReliabilityPolicy, durability: DurabilityPolicy
) -> QoSProfile:
    """A keep-last QoS profile of ``depth`` messages (every profile of the graph is one)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=reliability,
        durability=durability,
    )


#: Control topics (scales, pose, fine/voltage_cmd), subscribers: every sample matters (a lockstep
#: run waits for the answer to each sample, named by its stamp), reliable; a small keep-last depth
#: bounds the reader's queue so a slow loop sees fresh data, not a backlog.
CONTROL_QOS = keep_last(10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
#: Control topics, publishers: the same but a deep writer history (1 s at 1 kHz). Depth does not
#: take part in QoS matching; the writer's history is what a reliable writer can still resend, so a
#: reader that lags (the recorder during a burst) loses nothing unless it falls more than 1000
#: samples behind.
CONTROL_PUB_QOS = keep_last(1000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
#: pose_cmd publishers (the experiment): it publishes a whole schedule at start; reliable +
#: transient_local so that a late subscriber that asks for it (transient_local) still gets it;
#: depth >= any schedule we send.
COMMAND_QOS = keep_last(1000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
#: pose_cmd subscribers (fine_controller, recorder): reliable + volatile, which matches
#: transient_local *and* volatile publishers (a hand-sent ``ros2 topic pub`` of any durability).
#: The experiment publishes its schedule once the nodes it needs are matched (by name, whatever
#: else listens), so they need no history.
COMMAND_SUB_QOS = keep_last(1000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
#: /diagnostics: reliable, volatile, like diagnostic_updater (depth 10 so bursts from several nodes
#: survive).
DIAGNOSTICS_QOS = keep_last(10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
#: /clock as rclpy's time source subscribes to it (best effort, depth 1) and rosbag2's player
#: offers it.
CLOCK_QOS = keep_last(1, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(t_ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> ``builtin_interfaces/Time``."""
    t = int(t_ns)
    return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)


def _finite3(values: Sequence[float], what: str, names: Sequence[str]) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise InvalidInputError(f'{what} must have 3 values, got {arr.size}')
    for name, value in zip(names, arr):
        if not math.isfinite(value):
            raise InvalidInputError(f'{what} field {name} is not finite: {value!r}')
    return arr


def pose_to_msg(pose: ArrayLike) -> Pose:
    """(x, y, alpha) -> ``geometry_msgs/Pose`` (position (x, y, 0), rotation alpha about x)."""
    msg = Pose()
    set_pose(msg, *(float(v) for v in np.asarray(pose, dtype=float).reshape(3)))
    return msg


def set_pose(msg: Pose, x: float, y: float, alpha: float) -> None:
    """Write (x, y, alpha) into an existing ``geometry_msgs/Pose`` in place (as
    :func:`pose_to_msg`; for publishers that reuse one message per sample)."""
    msg.position.x, msg.position.y, msg.position.z = x, y, 0.0
    msg.orientation.x = math.sin(alpha / 2.0)
    msg.orientation.y = 0.0
    msg.orientation.z = 0.0
    msg.orientation.w = math.cos(alpha / 2.0)


def pose_from_msg(msg: Pose, *, what: str = 'pose') -> NDArray[np.float64]:
    """``geometry_msgs/Pose`` -> (x, y, alpha); alpha = 2 atan2(qx, qw).

    Raises
    ------
    InvalidInputError
        If a field is not finite (named in the message), the quaternion is far from unit length, or
        it rotates about another axis than x (|qy| or |qz| > 1e-6) -- the platform has only these 3
        DOF.
    """
    p, q = msg.position, msg.orientation
    _finite3((p.x, p.y, p.z), f'{what}.position', ('x', 'y', 'z'))
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    for name, value in zip(('x', 'y', 'z', 'w'), quat):
        if not math.isfinite(value):
            raise InvalidInputError(f'{what}.orientation field {name} is not finite: {value!r}')
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-3:
        raise InvalidInputError(f'{what}.orientation is not a unit quaternion (norm {norm:.6f})')
    if abs(q.y) > 1e-6 * norm or abs(q.z) > 1e-6 * norm:
        raise InvalidInputError(
            f'{what}.orientation must be a rotation about x only, got '
            f'(x={q.x}, y={q.y}, z={q.z}, w={q.w})'
        )
    return np.array([p.x, p.y, 2.0 * math.atan2(q.x, q.w)])


def pose_stamped(pose: ArrayLike, t_ns: int, *, frame_id: str = FRAME_BASE) -> PoseStamped:
    """A ``PoseStamped`` at time ``t_ns`` in ``frame_id``."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    msg.pose = pose_to_msg(pose)
    return msg


def scales_msg(readings: ArrayLike, t_ns: int) -> JointState:
    """Scale readings (m) -> ``JointState`` (names scale_1..3, position, stamp = sample time)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.name = list(SCALE_NAMES)
    msg.position = [float(v) for v in np.asarray(readings, dtype=float).reshape(-1)]
    return msg


def scales_from_msg(msg: JointState) -> NDArray[np.float64]:
    """``JointState`` -> scale readings (m) in the order scale_1..3 (matched by name)."""
    names = list(msg.name)
    if len(msg.position) != len(names):
        raise InvalidInputError(f'scales: {len(names)} names but {len(msg.position)} positions')
    try:
        idx = [names.index(n) for n in SCALE_NAMES]
    except ValueError:
        raise InvalidInputError(
            f'scales: names must contain {list(SCALE_NAMES)}, got {names}'
        ) from None
    return _finite3([msg.position[i] for i in idx], 'scales.position', SCALE_NAMES)


def voltage_msg(volts: ArrayLike, stamp_ns: int) -> VoltageCommand:
    """[V1, V2, V3] (absolute volts) answering the sample stamped ``stamp_ns`` ->
    ``VoltageCommand``."""
    msg = VoltageCommand()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.volts = [float(v) for v in np.asarray(volts, dtype=float).reshape(3)]
    return msg


def volts_from_msg(msg: VoltageCommand) -> tuple[int, NDArray[np.float64]]:
    """``VoltageCommand`` -> (stamp of the answered sample in ns, [V1, V2, V3]).

    Raises
    ------
    InvalidInputError
        A non-finite value (the field is named).
    """
    return stamp_to_ns(msg.header.stamp), _finite3(
        list(msg.volts), 'fine/voltage_cmd.volts', ('V1', 'V2', 'V3')
    )
