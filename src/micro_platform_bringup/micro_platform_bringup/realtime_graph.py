"""The real-time graph on the hardware bridge: the bridge hosts the inner loop, the experiment and
recorder run beside.

``micro-platform run --hardware emulator|udp://HOST:PORT`` (SPEC section 5) uses
:func:`inner_loop_hw_specs`:

* ``hardware_bridge`` with ``inner_loop: true`` and ``--autostart``: the loop process opens the
  device and runs BridgeCore + scales -> pose -> law -> DAC per sample; the fine_controller node
  lives in the bridge's process (its parameters are the bridge's ``fine_controller.*``) and hands
  its laws over (docs/architecture.md, "Real time");
* ``experiment`` (the schedule shifted by ``shift_s``, so that it reaches the loop before it is
  due) and ``recorder``. No kinematics node: the loop computes the pose and publishes it as
  telemetry.

With ``--hardware emulator`` :func:`start_device` starts ``device_emulator --stepping wall`` (the
stand-in for the board) for the run and returns its ``udp://127.0.0.1:PORT``; with an address, the
device must be running.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

from micro_platform_control.control.design_options import design_parameters
from micro_platform_control.params.tables import inner_loop_controller_parameters

from micro_platform_bringup.graph import NodeSpec, config_file, design_for_clock, sim_graph
from micro_platform_bringup.hw_run import REALTIME_BRIDGE_PARAMS

__all__ = ['INNER_LOOP_BRIDGE_PARAMS', 'REALTIME_GRAPH_ENV', 'inner_loop_hw_specs', 'start_device']

#: Environment of the real-time graph's processes: Fast DDS on UDP only, without its shared-memory
#: transport. The loop's host publishes 3 telemetry messages per sample (3000/s at 1 kHz), in
#: bursts of a few hundred when the machine is loaded; through shared memory, 15-85 % of them never
#: reached the recorder or any other subscriber at load 10-24 (reliable QoS, 10 s of writer
#: history, no UDP receive-buffer errors), and the steps' settling was read across the gaps. Over
#: UDP loopback the same runs recorded 4021 of 4026 samples.
REALTIME_GRAPH_ENV: dict[str, str] = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}

#: Bridge parameters of the real-time inner loop (the rest from config/hardware_bridge.yaml):
#: thresholds for a loaded shared machine, and a 0.4 ms wait for the device's answer (the loop has
#: one period for the exchange and the law; an answer that comes later is used at the next sample).
INNER_LOOP_BRIDGE_PARAMS: dict[str, Any] = {
    **REALTIME_BRIDGE_PARAMS,
    'reply_wait_s': 0.0004,
    'inner_loop': True,
    'autostart': True,
}


def inner_loop_hw_specs(
    *,
    address: str,
    controller: str,
    out: Path,
    experiment_file: str,
    rate_hz: float = 1000.0,
    fifo_priority: int = 50,
    design: Mapping[str, Any] | None = None,
    bridge_params: Mapping[str, Any] | None = None,
    controller_params: Mapping[str, Any] | None = None,
) -> list[NodeSpec]:
    """NodeSpecs of the real-time bridge graph (module docstring); ``design``: the laws' design
    options (:func:`~micro_platform_bringup.graph.design_for_clock`)."""
    options = design_for_clock(design, clock_mode='realtime')
    fc = {
        'controller': controller,
        'rate_hz': float(rate_hz),
        **design_parameters(options),
        **dict(controller_params or {}),
    }
    bridge = NodeSpec(
        'hardware_bridge',
        'micro_platform_hw.hardware_bridge',
        {
            'device_address': address,
            'sample_rate_hz': float(rate_hz),
            **INNER_LOOP_BRIDGE_PARAMS,
            **inner_loop_controller_parameters(fc),
            'inner_loop_fifo_priority': int(fifo_priority),
            **dict(bridge_params or {}),
        },
        [config_file('hardware_bridge.yaml')],
    )
    rest = sim_graph(
        controller=controller,
        out=out,
        clock_mode='realtime',
        experiment='steps',
        experiment_file=experiment_file,
        rate_hz=rate_hz,
        include=('experiment', 'recorder'),
        design=options,
    )
    for spec in rest:
        if spec.name == 'experiment':
            spec.params['wait_for_nodes'] = ['fine_controller', 'recorder']
    return [bridge, *rest]


def start_device(
    hardware: str, *, max_run_s: float, fifo_priority: int = 0, key_file: str = ''
) -> tuple[str, Callable[[], dict], str]:
    """``'emulator'``: start the device emulator (wall-clock stepping); else the address as given.

    The emulator stands in for the board, which has its own processor: with ``fifo_priority`` > 0
    every thread of it runs SCHED_FIFO at ``fifo_priority - 5`` where the OS permits, so that a
    loaded host does not become board latency (measured: at normal priority and load 16 it stopped
    answering for 0.25 s within a second).

    Returns the ``udp://HOST:PORT`` address, a function that stops what was started (its stats) and
    the link key file for the bridge (``key_file`` for a device, a fresh key shared with the
    emulator for ``'emulator'``).
    """
    if hardware != 'emulator':
        return hardware, dict, key_file
    import os

    from micro_platform_hw.emulator_process import start_emulator

    emu = start_emulator(
        '--port', '0', '--stepping', 'wall', max_run_s=max_run_s, ready_timeout_s=120.0
    )
    if fifo_priority > 5:
        try:
            for task in os.listdir(f'/proc/{emu.proc.pid}/task'):
                os.sched_setscheduler(int(task), os.SCHED_FIFO, os.sched_param(fifo_priority - 5))
        except OSError:
            pass  # normal scheduling: the run still works on an idle machine
    return emu.address, emu.stop, emu.key_file
