"""fine_controller with a gains file (``gains_file`` parameter): tuned laws load, switch
bumplessly, bad files stop it.

Real processes and messages: a lockstep graph (plant_simulator, kinematics, fine_controller at 1
kHz) as in test_graph_live.py, with the controller started on ``hinf`` and a gains file holding an
H-infinity law re-synthesised for a perturbed plant (wn x 0.8, zeta x 1.2, numerator kept; written
by ``save_laws``, the writer ``micro-platform autotune`` uses). The test's own node switches
``controller`` to ``hinf_tuned`` through the real parameter service.

Bumpless bound (as test_graph_live.py): at rest on a 1 um x target every command is within 5 mV of
the previous one; the held voltages differ from the bias by ~40 mV for 1 um, so a switch to a law
started from zero state would jump by about that, 8x the bound.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from micro_platform_interfaces.msg import VoltageCommand

from graph_helpers import Probe, assert_configure_refused, start_graph, test_domain_id
from micro_platform_control.control.gains_file import save_laws
from micro_platform_control.control.laws import design_laws
from micro_platform_control.nodes.conversions import CONTROL_QOS, DIAGNOSTICS_QOS, pose_stamped
from micro_platform_control.plant import PlantParameters
from micro_platform_bringup.graph import NodeSpec, sim_graph

pytestmark = pytest.mark.graph

DOMAINS = tuple(range(220, 230))
RATE_HZ = 1000.0


def _tuned_gains(path: Path, *, rate_hz: float = RATE_HZ) -> Path:
    plant = PlantParameters().scaled(frequency_factor=0.8, damping_factor=1.2)
    laws = design_laws(loop_rate_hz=rate_hz, params=plant, names=('hinf',))
    return save_laws(
        path,
        laws,
        plant={'natural_frequency_rad_s': plant.natural_frequency_rad_s},
        created_by='test_autotune_node',
    )


def _status(box: dict, node: str) -> dict[str, str]:
    for msg in reversed(box['diag'].messages):
        for st in msg.status:
            if st.name == f'/platform/{node}':
                return {kv.key: kv.value for kv in st.values}
    return {}


def test_tuned_law_from_gains_file_switches_bumplessly(tmp_path: Path) -> None:
    """hinf -> hinf_tuned via the parameter service; commands stay within 5 mV; gains_file is
    read-only."""
    gains = _tuned_gains(tmp_path / 'gains.yaml')
    specs = sim_graph(
        controller='hinf',
        clock_mode='lockstep',
        rate_hz=RATE_HZ,
        include=('plant_simulator', 'kinematics', 'fine_controller'),
        extra_params={
            'plant_simulator': {'command_timeout_s': 0.02, 'duration_s': 0.0},
            'fine_controller': {
                'gains_file': str(gains),
                'diagnostics_period_s': 0.2,
                'stale_timeout_s': 0.5,
            },
        },
    )
    domain, lock = test_domain_id(DOMAINS)
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path / 'logs')
    probe = Probe(domain)
    try:
        box = {
            'volts': probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS),
            'pose': probe.collect(PoseStamped, 'pose', CONTROL_QOS),
            'diag': probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
        }
        cmd_pub = probe.node.create_publisher(PoseStamped, 'pose_cmd', 10)
        try:
            probe.wait_for(lambda: len(box['volts']) > 50, timeout_s=60.0, what='the loop to run')
        except AssertionError as exc:
            logs = '\n'.join(f'--- {n}:\n{graph.log_text(n)[-800:]}' for n in graph.procs)
            raise AssertionError(f'{exc}\n{logs}') from None
        probe.wait_for(
            lambda: cmd_pub.get_subscription_count() >= 1, timeout_s=20.0, what='pose_cmd matched'
        )
        target = 1e-6
        start = len(box['pose'])
        cmd_pub.publish(pose_stamped((target, 0.0, 0.0), 0))

        def settled() -> bool:
            xs = [m.pose.position.x for m in box['pose'].messages[start:]]
            return len(xs) > 100 and all(abs(x - target) < 0.02 * target for x in xs[-100:])

        probe.wait_for(settled, timeout_s=30.0, what='x settled on the 1 um target under hinf')
        before = len(box['volts'])
        result = probe.set_parameters('/platform/fine_controller', {'controller': 'hinf_tuned'})[0]
        assert result.successful, result.reason
        probe.wait_for(
            lambda: _status(box, 'fine_controller').get('active_law') == 'hinf_tuned',
            timeout_s=10.0,
            what='diagnostics reporting hinf_tuned',
        )
        after = len(box['volts'])
        probe.wait_for(
            lambda: len(box['volts']) > after + 300,
            timeout_s=20.0,
            what='300 commands after the switch',
        )
        v = np.array([m.volts for m in box['volts'].messages[before - 50 :]])
        assert abs(np.mean(v[:50, 0]) - 5.0) > 0.02  # at rest off the bias: a bump would show
        steps = np.max(np.abs(np.diff(v, axis=0)), axis=1)
        assert steps.max() < 5e-3, f'largest command step around the switch: {steps.max():.4g} V'
        xs = np.array([m.pose.position.x for m in box['pose'].messages[-100:]])
        assert np.all(np.abs(xs - target) < 0.02 * target)  # the tuned law holds the target
        ro = probe.set_parameters('/platform/fine_controller', {'gains_file': str(gains)})[0]
        assert not ro.successful and 'read-only' in ro.reason.lower()
    finally:
        probe.close()
        graph.stop()
        lock.close()


@pytest.mark.parametrize('problem', ['not_yaml', 'wrong_rate'])
def test_bad_gains_file_fails_configure_with_a_message(problem: str, tmp_path: Path) -> None:
    """Malformed file / law for 10 kHz on a 1 kHz node: configure fails with one message naming the
    file and the problem; the node stays unconfigured."""
    if problem == 'not_yaml':
        gains = tmp_path / 'bad.yaml'
        gains.write_text('format: [unclosed\n')
        expected = 'is not valid YAML'
    else:
        gains = _tuned_gains(tmp_path / 'fast.yaml', rate_hz=10000.0)
        expected = "law 'hinf' is discretised for 10000 Hz but the node runs at rate_hz 1000 Hz"
    domain, lock = test_domain_id(DOMAINS)
    graph = start_graph(
        [
            NodeSpec(
                'fine_controller',
                'micro_platform_control.nodes.fine_controller',
                {'rate_hz': RATE_HZ, 'gains_file': str(gains)},
            )
        ],
        domain_id=domain,
        log_dir=tmp_path / 'logs',
    )
    try:
        with Probe(domain) as probe:
            assert_configure_refused(probe, graph, 'fine_controller', f'gains file {gains}')
    finally:
        graph.stop()
        lock.close()
    assert expected in graph.log_text('fine_controller'), graph.log_text('fine_controller')
