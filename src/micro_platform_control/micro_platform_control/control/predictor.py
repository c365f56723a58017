"""Delay-compensating feedback: a discrete Smith predictor around a decoupled PIDF (the 1 kHz robust law).

With ``d`` samples of computation delay the loop sees ``G(z) z^-d``. The Smith predictor feeds the
controller ``C`` the measured error corrected by what the model predicts the delay hides::

    u = C(z) (e - P0(z) (1 - z^-d) u)      =>    K(z) = C / (1 + C P0 (1 - z^-d))

per decoupled axis, with ``P0`` the ZOH model of ``wn^2/(s^2 + 2 zeta wn s + wn^2)`` at the loop period. On
the nominal plant the loop becomes ``C P0 z^-d / (1 + C P0)``: the delay leaves the characteristic equation,
and ``C`` can be tuned as if there were none. ``C`` is the ZOH-discretised parallel PIDF of
:func:`pid.pidf_controller`; the law is ``u = G(0)^-1 diag(K, K, K) e`` (the decoupler outside, as for every
per-axis law here). On a plant that differs from the model the delay comes back into the loop through the
mismatch, which is why the gains are tuned for the worst case of the 18-plant grid and checked on the 128
per-leg corners with one and two samples (``bench/tune_robust.py --structure smith``).
"""

from __future__ import annotations

import control
import numpy as np
import scipy.linalg

from micro_platform_control.control.mixsyn import decoupled_axis_plant
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import zoh_discretise

__all__ = ['smith_predictor_pidf']


def _axis_pidf(kp: float, ki: float, kd: float, tf_s: float) -> control.StateSpace:
    """``kp + ki/s + kd s/(tf s + 1)`` of one axis (continuous)."""
    for name, value in (('kp', kp), ('ki', ki), ('kd', kd)):
        if not (np.isfinite(value) and value >= 0):
            raise SynthesisError(f'PIDF gain {name} must be finite and >= 0, got {value!r}')
    if not (np.isfinite(tf_s) and tf_s > 0):
        raise SynthesisError(f'PIDF filter time tf_s must be > 0, got {tf_s!r}')
    return control.ss(control.tf([kd + kp * tf_s, kp + ki * tf_s, ki], [tf_s, 1.0, 0.0]))


def smith_predictor_pidf(params: PlantParameters, *, dt_s: float, delay_samples: int, kp: float, ki: float,
                         kd: float, tf_s: float) -> control.StateSpace:
    """The discrete Smith-predictor law of the module docstring, error (SI) -> volts about the bias, 3x3.

    Raises
    ------
    SynthesisError
        On a negative gain, ``tf_s <= 0`` or ``delay_samples < 1``.
    """
    if delay_samples < 1:
        raise SynthesisError(f'a Smith predictor needs delay_samples >= 1, got {delay_samples}')
    pidf = _axis_pidf(kp, ki, kd, tf_s)
    ac, bc = zoh_discretise(np.asarray(pidf.A), np.asarray(pidf.B), dt_s)
    c_axis = control.ss(ac, bc, pidf.C, pidf.D, dt_s)
    axis = decoupled_axis_plant(params)
    ap, bp = zoh_discretise(np.asarray(axis.A), np.asarray(axis.B), dt_s)
    model = control.ss(ap, bp, axis.C, axis.D, dt_s)
    delay = control.ss(np.eye(delay_samples, k=-1), np.eye(delay_samples, 1), np.eye(1, delay_samples, delay_samples - 1),
                       np.zeros((1, 1)), dt_s)
    mismatch = control.parallel(model, -control.series(delay, model))  # P0 (1 - z^-d)
    k_axis = control.feedback(c_axis, mismatch, sign=-1)
    decoupler = np.linalg.inv(params.dc_gain)
    a = scipy.linalg.block_diag(*[np.asarray(k_axis.A)] * 3)
    b = scipy.linalg.block_diag(*[np.asarray(k_axis.B)] * 3)
    c = decoupler @ scipy.linalg.block_diag(*[np.asarray(k_axis.C)] * 3)
    d = decoupler * float(np.asarray(k_axis.D)[0, 0])
    return control.ss(a, b, c, d, dt_s)
