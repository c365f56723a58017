"""The fine controller never runs a law that is unstable at its rate (the paper's PID at 1 kHz)."""

from __future__ import annotations

import pytest

from graph_helpers import Probe, assert_configure_refused, start_graph, test_domain_id
from micro_platform_bringup.graph import Graph, GraphError, NodeSpec, sim_graph
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.robustness import nominal_loop_radius

DOMAINS = tuple(range(160, 170))


def test_paper_pid_is_unstable_at_1khz_and_stable_at_10khz() -> None:
    assert nominal_loop_radius(design_laws(loop_rate_hz=1000.0, names=('pid',))['pid']) > 1.0
    assert nominal_loop_radius(design_laws(loop_rate_hz=10000.0, names=('pid',))['pid']) < 1.0


@pytest.mark.graph
def test_launcher_stops_the_graph_when_the_controller_refuses_its_law(tmp_path) -> None:  # noqa: ANN001
    """``micro-platform run --controller pid`` at 1 kHz: the controller's configure fails, the
    launcher stops every node and raises with the controller's reason (no traceback in its log, no
    process left)."""
    domain, lock = test_domain_id(DOMAINS)
    graph = Graph(
        sim_graph(controller='pid', out=tmp_path / 'bag'),
        domain_id=domain,
        log_dir=tmp_path / 'logs',
        env={'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
    )
    try:
        with pytest.raises(GraphError) as info:
            graph.start()
    finally:
        lock.close()
    message = str(info.value)
    assert message.startswith('/platform/fine_controller: configure failed'), message
    assert "controller 'pid' is unstable at 1000 Hz on the nominal plant" in message, message
    assert all(code is not None for code in graph.poll().values()), graph.poll()
    assert 'Traceback' not in graph.log_text('fine_controller')


@pytest.mark.graph
def test_unstable_gains_file_law_is_gated_like_a_built_in_one(tmp_path) -> None:  # noqa: ANN001
    """hinf with its output matrices c and d negated (positive feedback): the node refuses to
    configure with it from a gains file, with the same reason as for a built-in law, and stays
    unconfigured."""
    import dataclasses

    from micro_platform_control.control.gains_file import save_laws

    good = design_laws(loop_rate_hz=1000.0, names=('hinf',))['hinf']
    bad = dataclasses.replace(good, c=-good.c, d=-good.d)
    assert nominal_loop_radius(bad) >= 1.0 > nominal_loop_radius(good)
    path = save_laws(tmp_path / 'gains.yaml', {'hinf': bad})
    domain, lock = test_domain_id(DOMAINS)
    graph = start_graph(
        [
            NodeSpec(
                'fine_controller',
                'micro_platform_control.nodes.fine_controller',
                {'rate_hz': 1000.0, 'controller': 'hinf_tuned', 'gains_file': str(path)},
            )
        ],
        domain_id=domain,
        log_dir=tmp_path / 'logs',
    )
    try:
        with Probe(domain) as probe:
            assert_configure_refused(
                probe,
                graph,
                'fine_controller',
                "controller 'hinf_tuned' is unstable at 1000 Hz on the nominal plant",
            )
    finally:
        graph.stop()
        lock.close()
