"""Two-degree-of-freedom law: model-based step feedforward plus robust feedback on the model error.

Structure (all discrete, at the loop rate, for a law whose output is applied ``delay`` samples
later)::

    u[k]  = sum_j G_j r[k-j]  +  K_fb(v)[k]                  feedforward + feedback (volts about the bias)
    v[k]  = e[k] + (y_m[k] - r[k]),   y_m[k] = sum_j M_j dr[k-j]   feedback acts on the *model* error y_m - y

``G_j = F_j - F_{j-1}`` are the taps whose step response is the time-optimal unit-step input
``F_j`` of :mod:`.feedforward` (designed for the same delay), and ``M_j`` is the model's response
to it. On the nominal plant ``y = y_m``, so ``v = 0`` and the response is exactly the feedforward's
(which settles in the minimum number of samples without ringing between them); on another plant the
feedback ``K_fb`` (the per-axis H-infinity law by default) removes the difference. The feedback
loop is only ``K_fb`` (the reference path is outside it), so margins and robust stability are those
of ``K_fb``.

Realisation: a shift register ``z_i = r[k-i]`` (i = 1..H) plus the feedback states ``xi``::

    z_1+ = r,  z_(i+1)+ = z_i,   xi+ = a_f xi + b_f v,   v = e + P_0 r + sum_i P_i z_i,
    u = G_0 r + sum_i G_i z_i + c_f xi + d_f v,   P_0 = M_0 - I,  P_i = M_i - M_(i-1)

with ``sum_i P_i = 0`` (the model settles at the reference), so a steady reference gives ``v = e``.
"""  # noqa: E501

from __future__ import annotations

import numpy as np

from micro_platform_control.control.feedforward import StepFeedforward
from micro_platform_control.control.runtime import DiscreteLaw, default_antiwindup_gain
from micro_platform_control.errors import SynthesisError

__all__ = ['two_dof_law']


def two_dof_law(
    *,
    feedback: DiscreteLaw,
    feedforward: StepFeedforward,
    name: str,
    tracking_time_s: float | None = None,
) -> DiscreteLaw:
    """Assemble the two-degree-of-freedom law of the module docstring as one :class:`DiscreteLaw`.

    Parameters
    ----------
    feedback : DiscreteLaw
        The feedback law K_fb on the model error (same sample time).
    feedforward : StepFeedforward
        Unit-step sequences designed for this sample time and the computation delay the law will
        see.
    name : str
    tracking_time_s : float, optional
        Anti-windup tracking time for the feedback states (default: the runtime's default).

    Raises
    ------
    SynthesisError
        If the sample times differ.
    """
    ff = feedforward
    if not np.isclose(feedback.dt_s, ff.dt_s, rtol=1e-12):
        raise SynthesisError(
            f'feedback law at {feedback.dt_s} s and feedforward at {ff.dt_s} s differ'
        )
    h_ff = ff.volts_per_unit.shape[0]
    delay = ff.delay_samples
    steady = ff.steady_volts_per_unit
    # F_j: the input the law must *compute* j samples after the command (applied at j + delay)
    n_taps = h_ff - delay
    f_seq = [ff.volts_per_unit[j + delay] for j in range(n_taps)] + [steady]
    g_taps = [f_seq[0]] + [f_seq[j] - f_seq[j - 1] for j in range(1, len(f_seq))]
    m_seq = [ff.outputs_per_unit[j] for j in range(ff.outputs_per_unit.shape[0] - 1)] + [np.eye(3)]
    p_taps = [m_seq[0] - np.eye(3)] + [m_seq[j] - m_seq[j - 1] for j in range(1, len(m_seq))]
    h = max(len(g_taps), len(p_taps)) - 1  # register length: taps 1..H act on z_1..z_H
    g_taps += [np.zeros((3, 3))] * (h + 1 - len(g_taps))
    p_taps += [np.zeros((3, 3))] * (h + 1 - len(p_taps))

    af, bf, cf, df = feedback.a, feedback.b, feedback.c, feedback.d
    nf = af.shape[0]
    nz = 3 * h
    n = nz + nf
    a = np.zeros((n, n))
    b = np.zeros((n, 3))
    c = np.zeros((3, n))
    b_ref = np.zeros((n, 3))
    for i in range(1, h):  # z_(i+1)+ = z_i
        a[3 * i : 3 * i + 3, 3 * (i - 1) : 3 * i] = np.eye(3)
    b_ref[0:3] = np.eye(3)  # z_1+ = r
    p_z = np.hstack(p_taps[1:])  # (3, 3H)
    g_z = np.hstack(g_taps[1:])
    a[nz:, :nz] = bf @ p_z
    a[nz:, nz:] = af
    b[nz:] = bf
    b_ref[nz:] = bf @ p_taps[0]
    c[:, :nz] = g_z + df @ p_z
    c[:, nz:] = cf
    d = df.copy()
    d_ref = g_taps[0] + df @ p_taps[0]
    ref_init = np.zeros((n, 3))
    ref_init[:nz] = np.tile(np.eye(3), (h, 1))
    # anti-windup acts on the feedback states only (the register is the reference history)
    gain = np.zeros((n, 3))
    kwargs = {} if tracking_time_s is None else {'tracking_time_s': tracking_time_s}
    gain[nz:] = (
        feedback.antiwindup_gain
        if feedback.antiwindup_gain is not None
        else default_antiwindup_gain(af, cf, dt_s=feedback.dt_s, **kwargs)
    )
    info = {
        'order': int(n),
        'variant': f'2dof: {ff.kind} feedforward ({ff.settle_samples} samples, '
        f'delay {delay}) + {feedback.info.get("variant", feedback.name)} feedback',
        'feedback': feedback.name,
        'feedforward_settle_samples': int(ff.settle_samples),
        'feedforward_taps': int(h + 1),
        'gamma': feedback.info.get('gamma'),
        'h2_norm': feedback.info.get('h2_norm'),
        'design_delay_samples': int(delay),
        'details': {'feedback_order': int(nf), 'register_states': int(nz)},
    }
    return DiscreteLaw(
        name=name,
        a=a,
        b=b,
        c=c,
        d=d,
        dt_s=feedback.dt_s,
        antiwindup_gain=gain,
        info=info,
        b_ref=b_ref,
        d_ref=d_ref,
        ref_init=ref_init,
    )
