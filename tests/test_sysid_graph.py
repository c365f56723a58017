"""Identification of a sine-dwell run recorded through the real node graph (lockstep simulator).

A short plan (3 frequencies around the nominal 35.5 Hz resonance, 2 + 3 cycles each, all three
channels) is run by the experiment node against the lockstep plant_simulator and kinematics,
recorded by the recorder; ``sysid_run`` on that bag must recover the simulator's plant (the nominal
PlantParameters, no noise).

Root cause of an old failure (wn 283 rad/s, zeta 1.12, extra segments on such a bag): header-less
voltage commands were placed by their log time, the recorder's receive time, which in lockstep runs
up to ~0.1 s ahead of the sample they answer. Commands now carry the stamp of the sample they
answer and sysid pairs by stamp (analysis/pairing.py).

Tolerances (the brief's): wn and zeta within 1 %, each DC gain within 2 % of the largest entry of
its output row (rows have different units, m/V and rad/V). The data are noise-free and the model is
exact (ZOH at the sample period, zero computation delay in lockstep), so the fit lands at ~1e-5; a
one-sample misplacement of the input, as the log-time pairing gives, moves wn by several percent
and fails.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from graph_helpers import start_graph, test_domain_id
from micro_platform_control.analysis.run import load_run
from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.analysis.sysid import sysid_run
from micro_platform_control.errors import BagError
from micro_platform_control.plant import PlantParameters
from micro_platform_bringup.graph import sim_graph

pytestmark = pytest.mark.graph

RATE_HZ = 1000.0
PLAN_FIELDS = {
    'frequencies_hz': [20.0, 40.0, 80.0],
    'settle_cycles': 2,
    'dwell_cycles': 3,
    'rest_s': 0.03,
    'lead_s': 0.02,
}
DOMAINS = tuple(range(220, 230))


def _recorded_counts(bag: Path) -> tuple[int, int]:
    """(pose, voltage) messages in the bag written so far (the recorder flushes every 0.5 s)."""
    try:
        run = load_run(bag, need_volts=True, progress=False)
    except BagError:
        return 0, 0
    return run.pose_t_s.size, run.volts_t_s.size


@pytest.fixture(scope='module')
def dwell_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Record the short sine-dwell plan through simulator, kinematics, experiment and recorder
    (lockstep)."""
    plan = SineDwellPlan(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in PLAN_FIELDS.items()}
    )
    tmp = tmp_path_factory.mktemp('sysid_graph')
    out = tmp / 'bag'
    specs = sim_graph(
        experiment='sine_dwell',
        out=out,
        rate_hz=RATE_HZ,
        duration_s=plan.duration_s,
        extra_params={'experiment': {f'sine_dwell.{k}': v for k, v in PLAN_FIELDS.items()}},
    )
    n = int(round(plan.duration_s * RATE_HZ))
    domain, lock = test_domain_id(DOMAINS)
    graph = start_graph(specs, domain_id=domain, log_dir=tmp / 'logs')
    try:
        assert graph.wait_for_exit('plant_simulator', timeout_s=45.0) == 0, graph.log_text(
            'plant_simulator'
        )
        deadline = (
            time.monotonic() + 10.0
        )  # the recorder flushes every 0.5 s: wait for the last samples
        while _recorded_counts(out) != (n, n):
            assert time.monotonic() < deadline, f'bag holds {_recorded_counts(out)} of {n} samples'
            time.sleep(0.2)
    finally:
        graph.stop()
        lock.close()
    return out


def test_graph_recorded_voltages_are_the_plan_sample_for_sample(dwell_bag: Path) -> None:
    """One command per pose sample, stamped with that sample, and command k is the plan at pose
    stamp t_k."""
    run = load_run(dwell_bag, need_volts=True)
    assert run.volts_stamped
    np.testing.assert_array_equal(run.volts_t_s, run.pose_t_s)
    plan = SineDwellPlan(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in PLAN_FIELDS.items()}
    )
    assert run.volts.shape == run.pose.shape
    np.testing.assert_array_equal(run.volts, plan.volts_at(run.pose_t_s))


def test_sysid_recovers_the_simulated_plant_from_the_graph_bag(dwell_bag: Path) -> None:
    """wn, zeta within 1 %; gains within 2 % of the row's largest entry; 9 segments at the 3 plan
    frequencies."""
    true = PlantParameters()
    r = sysid_run(load_run(dwell_bag, need_volts=True))
    assert r.pairing == 'stamp' and not r.warnings
    assert len(r.segments) == 9
    np.testing.assert_allclose(r.frequencies_hz, PLAN_FIELDS['frequencies_hz'], rtol=1e-3)
    assert r.delay_samples == 0
    assert r.natural_frequency_rad_s == pytest.approx(true.natural_frequency_rad_s, rel=0.01)
    assert r.damping_ratio == pytest.approx(true.damping_ratio, rel=0.01)
    k_true = true.dc_gain
    row_max = np.max(np.abs(k_true), axis=1, keepdims=True)
    assert np.all(np.abs(r.dc_gain - k_true) <= 0.02 * row_max), (r.dc_gain, k_true)
