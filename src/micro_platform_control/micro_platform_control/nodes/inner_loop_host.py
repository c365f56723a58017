"""The ROS side of the real-time inner loop: the node that owns the I/O hosts the loop process.

At real-time rates the fine loop does not cross DDS (SPEC section 8; docs/architecture.md, "Real
time"). The node that owns the device (``plant_simulator`` in real time, ``hardware_bridge`` with
``inner_loop: true``) creates an :class:`InnerLoopHost`; the ``fine_controller`` node, built in the
same process, designs its laws as always and hands them to the host (:meth:`InnerLoopHost.attach`);
the host starts :class:`~micro_platform_control.realtime.process.LoopProcess`, which runs scales ->
pose -> law -> volts against the device in its own process. From then on:

* ``pose_cmd`` accepted by the fine_controller -> :meth:`set_reference_at`: the command takes
  effect at the first loop sample whose time is >= its stamp (stamps are mapped from the ROS clock
  to the loop's CLOCK_MONOTONIC sample grid; a stamp in the past applies at the next sample);
* ``controller`` switched on the fine_controller -> :meth:`switch` (bumpless, at the next sample);
* telemetry, off the hot path: every ``telemetry_period_s`` the host drains the loop's ring and
  publishes every sample on ``scales`` (JointState), ``pose`` (PoseStamped) and
  ``fine/voltage_cmd`` (VoltageCommand, stamp = the sample's stamp), stamped with the sample's read
  time on the ROS clock, so the recorder and ``micro-platform analyze`` see the same topics as in
  the graph of separate processes;
* timing: ``realtime/timing`` (std_msgs/Float64MultiArray ``[rate_hz, samples, deadline_misses,
  skipped_samples, period_jitter_p99_s, max_late_s]``, each ``diagnostics_period_s``, recorded,
  read by ``analyze --json`` as its ``realtime`` block) and the same numbers in ``/diagnostics``.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from micro_platform_interfaces.msg import VoltageCommand
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import (
    CONTROL_PUB_QOS,
    DIAGNOSTICS_QOS,
    pose_stamped,
    scales_msg,
    set_pose,
    voltage_msg,
)
from micro_platform_control.realtime.timing import TIMING_FIELDS, TIMING_TOPIC, RealtimeSettings

if (
    TYPE_CHECKING
):  # the loop's modules import the control library: loaded only when a loop is hosted
    from micro_platform_control.control.runtime import DiscreteLaw
    from micro_platform_control.realtime.inner_loop import SupervisorLimits
    from micro_platform_control.realtime.process import LoopProcess

__all__ = [
    'InnerLoopHost',
    'TELEMETRY_PUB_QOS',
    'TIMING_TOPIC',
    'TIMING_FIELDS',
    'inner_loop_settings',
    'controller_overrides',
]

#: Telemetry publishers: CONTROL_PUB_QOS with a writer history of 10 s at 1 kHz. The host publishes
#: in bursts whenever it ran late (it is a normal-priority process; 3 messages per sample cost it
#: about 0.2 ms in rclpy), and a reliable writer drops what its history no longer holds before the
#: middleware sent it: with 1 s of history, a loaded machine (load 12-24) lost up to 85 % of the
#: samples at every subscriber.
TELEMETRY_PUB_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10_000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


class InnerLoopHost:
    """See the module docstring.

    Parameters
    ----------
    node : rclpy Node
        The I/O node; the publishers and timers are its own.
    rate_hz : float, keyword-only
    device_factory : str, keyword-only
        ``'module:function'`` building the device in the loop process.
    device_kwargs : mapping, keyword-only
    safe_voltage : float or 3 floats, keyword-only
        Where an OVERRUN fault parks the output.
    settings : RealtimeSettings, keyword-only
    limits : SupervisorLimits, optional, keyword-only
    telemetry_period_s, diagnostics_period_s : float, keyword-only
    """

    def __init__(
        self,
        node: Node,
        *,
        rate_hz: float,
        device_factory: str,
        device_kwargs: Mapping[str, Any],
        safe_voltage: float | Sequence[float],
        settings: RealtimeSettings,
        limits: 'SupervisorLimits | None' = None,
        slew_v_per_s: float = 1000.0,
        telemetry_period_s: float = 0.005,
        diagnostics_period_s: float = 1.0,
    ) -> None:
        self.node = node
        self.rate_hz = float(rate_hz)
        self.period_ns = int(round(1e9 / self.rate_hz))
        self._factory = device_factory
        self._kwargs = dict(device_kwargs)
        self._safe = safe_voltage
        self._settings = settings
        self._limits = limits
        self._slew = float(slew_v_per_s)
        self.loop: 'LoopProcess | None' = None
        self.error: str | None = None
        self._scales_pub = node.create_publisher(JointState, 'scales', TELEMETRY_PUB_QOS)
        self._pose_pub = node.create_publisher(PoseStamped, 'pose', TELEMETRY_PUB_QOS)
        self._volts_pub = node.create_publisher(
            VoltageCommand, 'fine/voltage_cmd', TELEMETRY_PUB_QOS
        )
        self._timing_pub = node.create_publisher(Float64MultiArray, TIMING_TOPIC, CONTROL_PUB_QOS)
        self._diag_pub = node.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._telemetry_timer = node.create_timer(
            float(telemetry_period_s), self.publish_telemetry, clock=steady
        )
        self._diag_timer = node.create_timer(
            float(diagnostics_period_s), self.publish_timing, clock=steady
        )
        self._fault_reported: str | None = None
        self.samples_published = 0
        self._messages = (
            scales_msg(np.zeros(3), 0),
            pose_stamped(np.zeros(3), 0),
            voltage_msg(np.zeros(3), 0),
        )

    # -- the fine_controller's side ---------------------------------------------------------------
    def attach(
        self,
        *,
        laws: 'Mapping[str, DiscreteLaw]',
        active: str,
        voltage_bias: float,
        voltage_min: float,
        voltage_max: float,
        reference: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> list[str]:
        """Start the loop process with the controller's laws (raises ControllerError if it cannot
        start)."""
        from micro_platform_control.realtime.process import LoopProcess

        self.loop = LoopProcess(
            laws=laws,
            active=active,
            rate_hz=self.rate_hz,
            device_factory=self._factory,
            device_kwargs=self._kwargs,
            reference=reference,
            safe_voltage=self._safe,
            slew_v_per_s=self._slew,
            limits=self._limits,
            voltage_bias=voltage_bias,
            voltage_min=voltage_min,
            voltage_max=voltage_max,
            settings=self._settings,
            start_delay_s=0.5,
            telemetry_capacity=max(1 << 14, int(self.rate_hz * 30)),
        )
        notes = self.loop.start(timeout_s=60.0)
        for note in notes:
            self.node.get_logger().info(f'inner loop: {note}')
        self.node.get_logger().info(
            f'inner loop running at {self.rate_hz:g} Hz in its own process '
            f'(law {active}, device {self._factory})'
        )
        return notes

    def _ros_minus_mono_ns(self) -> int:
        """ROS clock minus CLOCK_MONOTONIC (ns): the tightest of 5 bracketed readings, so that a
        preemption between the two clock reads (ms on a loaded machine) does not shift every
        stamp."""
        best, offset = None, 0
        for _ in range(5):
            m1 = time.monotonic_ns()
            ros = self.node.get_clock().now().nanoseconds
            m2 = time.monotonic_ns()
            if best is None or m2 - m1 < best:
                best, offset = m2 - m1, ros - (m1 + m2) // 2
            if best < 20_000:
                break
        return offset

    def set_reference_at(self, stamp_ns: int, pose: Sequence[float]) -> None:
        """Target ``pose`` from the first sample at or after ``stamp_ns`` (ROS clock); 0 or past:
        the next one."""
        if self.loop is None or self.loop.start_ns is None:
            return
        mono = stamp_ns - self._ros_minus_mono_ns()
        now_sample = (time.monotonic_ns() - self.loop.start_ns) // self.period_ns + 2
        sample = (
            int(math.ceil((mono - self.loop.start_ns) / self.period_ns)) + 1
        )  # 1-based step count
        self.loop.schedule_references([(max(sample, now_sample), tuple(float(v) for v in pose))])
        self.node.get_logger().debug(
            f'pose_cmd stamped {stamp_ns} ns -> loop sample {max(sample, now_sample)} '
            f'(now {now_sample})'
        )

    def switch(self, name: str) -> None:
        """Switch the loop's active law at its next sample."""
        if self.loop is not None:
            self.loop.switch(name)

    # -- telemetry --------------------------------------------------------------------------------
    def publish_telemetry(self) -> None:
        """Drain the loop's ring and publish every sample (scales, pose, voltage_cmd)."""
        loop = self.loop
        if loop is None:
            return
        t = loop.drain()
        offset = self._ros_minus_mono_ns()
        # one message per topic, refilled per sample: building a message costs rclpy 25-60 us,
        # filling one 2 us (the messages are serialised by publish)
        m_scales, m_pose, m_volts = self._messages
        scales_ok = np.all(np.isfinite(t['scales']), axis=1).tolist()
        pose_ok = np.all(np.isfinite(t['pose']), axis=1).tolist()
        for stamp_ns, scales, pose, volts, s_ok, p_ok in zip(
            t['stamp_ns'].tolist(),
            t['scales'].tolist(),
            t['pose'].tolist(),
            t['volts'].tolist(),
            scales_ok,
            pose_ok,
        ):
            sec, nanosec = divmod(stamp_ns + offset, 1_000_000_000)
            if s_ok:
                m_scales.header.stamp.sec, m_scales.header.stamp.nanosec = sec, nanosec
                m_scales.position = scales
                self._scales_pub.publish(m_scales)
            if p_ok:
                m_pose.header.stamp.sec, m_pose.header.stamp.nanosec = sec, nanosec
                set_pose(m_pose.pose, *pose)
                self._pose_pub.publish(m_pose)
            m_volts.header.stamp.sec, m_volts.header.stamp.nanosec = sec, nanosec
            m_volts.volts = volts
            self._volts_pub.publish(m_volts)
        self.samples_published += int(t['stamp_ns'].size)
        if loop.fault and loop.fault != self._fault_reported:
            self._fault_reported = loop.fault
            self.node.get_logger().error(
                f'inner loop {loop.fault}; output ramps to the safe voltage {self._safe} V'
            )
        if loop.error and loop.error != self.error:
            self.error = loop.error
            self.node.get_logger().error(
                f'inner loop process failed: {loop.error.splitlines()[0]}'
            )

    def timing(self) -> dict[str, float | int]:
        """The loop's timing block (zeros before it starts)."""
        if self.loop is None:
            return {k: 0 for k in TIMING_FIELDS}
        return self.loop.timing()

    def publish_timing(self) -> None:
        """``realtime/timing`` and a ``/diagnostics`` status with the loop's timing and state."""
        if self.loop is None:
            return
        timing = self.timing()
        msg = Float64MultiArray()
        msg.data = [float(timing[k]) for k in TIMING_FIELDS]
        self._timing_pub.publish(msg)
        fault = self.loop.fault
        level = (
            diag.ERROR
            if (fault or self.loop.error)
            else (diag.WARN if timing['deadline_misses'] else diag.OK)
        )
        text = fault or (
            f'inner loop failed: {self.loop.error.splitlines()[0]}'
            if self.loop.error
            else f'inner loop {self.loop.active} at {self.rate_hz:g} Hz'
        )
        values: dict[str, float | int | str] = {f'inner_loop_{k}': v for k, v in timing.items()}
        values.update(
            {
                'inner_loop_active_law': self.loop.active,
                'inner_loop_fault': fault or 'NONE',
                'inner_loop_settings': '; '.join(self.loop.notes) or 'normal scheduling',
                'telemetry_samples_published': self.samples_published,
                'telemetry_dropped': self.loop.ring.dropped
                if self.loop.ring.header is not None
                else 0,
            }
        )
        status = diag.status(
            f'{self.node.get_fully_qualified_name()}/inner_loop', level, text, values
        )
        self._diag_pub.publish(diag.array(self.node.get_clock().now().to_msg(), [status]))

    def stop(self) -> dict[str, Any] | None:
        """Stop the loop (the device parks if it can), publish what is left, free the ring."""
        if self.loop is None:
            return None
        final = self.loop.stop()
        try:
            self.publish_telemetry()
            self.publish_timing()
        except Exception:  # noqa: BLE001 - the context may already be shut down at exit
            pass
        self.loop.close()
        self.loop = (
            None  # stopped for good: a second stop() is a no-op, attach() starts a new loop
        )
        return final


# The parameters of an I/O node that hosts the inner loop are
# micro_platform_control.params.tables.INNER_LOOP_PARAMETERS, part of that node's table.


def inner_loop_settings(node: Node) -> 'tuple[RealtimeSettings, SupervisorLimits]':
    """The loop's OS settings and overrun limits from the node's parameters (InvalidInputError if
    bad)."""
    from micro_platform_control.realtime.inner_loop import SupervisorLimits

    gp = lambda name: node.get_parameter(name).value  # noqa: E731
    prio = int(gp('inner_loop_fifo_priority'))
    cpus = tuple(int(c) for c in gp('inner_loop_cpus') if int(c) >= 0)
    settings = RealtimeSettings(
        fifo_priority=prio or None,
        cpus=cpus or None,
        lock_memory=bool(gp('inner_loop_lock_memory')),
    )
    limits = SupervisorLimits(
        max_consecutive_misses=int(gp('inner_loop_max_consecutive_misses')),
        max_miss_rate=float(gp('inner_loop_max_miss_rate')),
    )
    return settings, limits


def controller_overrides(node: Node) -> list:
    """The ``fine_controller.*`` parameters of the host node as rclpy parameter overrides for the
    in-process fine_controller (the prefix removed; the table
    :data:`~micro_platform_control.params.tables.INNER_LOOP_CONTROLLER_PARAMETERS`)."""
    from rclpy.parameter import Parameter

    from micro_platform_control.params.tables import (
        INNER_LOOP_CONTROLLER_PARAMETERS,
        INNER_LOOP_CONTROLLER_PREFIX,
    )

    n = len(INNER_LOOP_CONTROLLER_PREFIX)
    return [
        Parameter(spec.name[n:], value=node.get_parameter(spec.name).value)
        for spec in INNER_LOOP_CONTROLLER_PARAMETERS
    ]
