"""The fine controller never runs a law that is unstable at its rate (the paper's PID at 1 kHz)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from graph_helpers import test_domain_id
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.robustness import nominal_loop_radius

DOMAINS = tuple(range(160, 170))


def test_paper_pid_is_unstable_at_1khz_and_stable_at_10khz() -> None:
    assert nominal_loop_radius(design_laws(loop_rate_hz=1000.0, names=('pid',))['pid']) > 1.0
    assert nominal_loop_radius(design_laws(loop_rate_hz=10000.0, names=('pid',))['pid']) < 1.0


@pytest.mark.graph
def test_node_refuses_to_start_an_unstable_law() -> None:
    domain, lock = test_domain_id(DOMAINS)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    try:
        proc = subprocess.run([sys.executable, '-m', 'micro_platform_control.nodes.fine_controller', '--ros-args',
                               '-r', '__ns:=/platform', '-p', 'rate_hz:=1000.0', '-p', 'controller:=pid'],
                              env=env, capture_output=True, text=True, timeout=120)
    finally:
        lock.close()
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "controller 'pid' is unstable at 1000 Hz on the nominal plant" in proc.stdout, proc.stdout
    assert 'Traceback' not in proc.stdout + proc.stderr


def test_unstable_gains_file_law_is_gated_like_a_built_in_one(tmp_path) -> None:  # noqa: ANN001
    """hinf with its output matrices c and d negated (positive feedback): the node refuses to start it from a
    gains file, with the same reason as for a built-in law."""
    import dataclasses

    from micro_platform_control.control.gains_file import save_laws

    good = design_laws(loop_rate_hz=1000.0, names=('hinf',))['hinf']
    bad = dataclasses.replace(good, c=-good.c, d=-good.d)
    assert nominal_loop_radius(bad) >= 1.0 > nominal_loop_radius(good)
    path = save_laws(tmp_path / 'gains.yaml', {'hinf': bad})
    domain, lock = test_domain_id(DOMAINS)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    try:
        proc = subprocess.run([sys.executable, '-m', 'micro_platform_control.nodes.fine_controller', '--ros-args',
                               '-r', '__ns:=/platform', '-p', 'rate_hz:=1000.0', '-p', 'controller:=hinf_tuned',
                               '-p', f'gains_file:={path}'], env=env, capture_output=True, text=True, timeout=120)
    finally:
        lock.close()
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "controller 'hinf_tuned' is unstable at 1000 Hz on the nominal plant" in proc.stdout, proc.stdout
    assert 'Traceback' not in proc.stdout + proc.stderr
