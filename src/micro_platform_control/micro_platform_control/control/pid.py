"""PID-based controller of the paper (Sec. IV.A, eq. 10, Fig. 6): DC decoupling plus SIMC-tuned PID
per axis.

Decoupling (Fig. 6): the precompensator is the inverse DC gain ``G(0)^-1``. Every entry of eq. (9)
shares the denominator ``s^2 + 2 zeta wn s + wn^2``, so the decoupled plant is exactly diagonal,

.. math:: G(s) G(0)^{-1} = \\frac{\\omega_n^2}{s^2 + 2\\zeta\\omega_n s + \\omega_n^2} I,

three identical second-order loops of unit DC gain (nominal ``wn = 223.05 rad/s``, ``zeta =
0.910``).

Tuning (Skogestad 2003, "SIMC"): for ``k / ((tau1 s + 1)(tau2 s + 1))`` with no dead time (theta =
0) the series PID is

.. math:: K_c = \\frac{\\tau_1}{k (\\tau_c + \\theta)},\\qquad \\tau_I = \\min(\\tau_1, 4(\\tau_c + \\theta)),
          \\qquad \\tau_D = \\tau_2 .

The paper's numbers follow with ``k = 1`` (decoupled), ``tau1 = tau2 = tau0 = 1/wn = 4.483 ms``
(the critically-damped reading of a zeta = 0.91 plant: ``(tau0 s + 1)^2``) and the closed-loop time
constant ``tau_c = 0.6 ms``: ``K_c = 4.483/0.6 = 7.47``, ``tau_I = tau_D = 4.48e-3 s``. The paper's
``tau_I = tau1`` is SIMC's rule *without* the ``min(., 4 tau_c)`` clip (which would give 2.4 ms):
:func:`simc_series_pid` takes ``integral_rule='tau1'`` (paper, default) or ``'simc'``.

Eq. (10) with a derivative filter (``tau_F = tau_D / N``, needed for a proper, implementable law):

.. math:: D(s) = K_c\\,\\frac{\\tau_I s + 1}{\\tau_I s}\\,\\frac{\\tau_D s + 1}{\\tau_F s + 1}\\, I_{3\\times 3},
          \\qquad u = G(0)^{-1} D(s)\\, e .

Realisation per axis (states: integral of the error ``x_I`` [output units s], filter state
``x_F``)::

    x_I' = e,   x_F' = (e - x_F) / tau_F,   u_axis = Kc N e + (Kc / tau_I) x_I + R x_F,
    R = -Kc tau_F (1 - tau_I/tau_F)(1 - tau_D/tau_F) / tau_I     (partial fractions of D(s)).
"""  # noqa: E501

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import control
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from micro_platform_control.control.defaults import (
    DEFAULT_DERIVATIVE_FILTER_N,
    DEFAULT_TAU_C_S,
    ROBUST_LOOP_RATE_HZ,
    ROBUST_PIDF,
    ROBUST_RISE_TIME_S,
)
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters

__all__ = [
    'DEFAULT_TAU_C_S',
    'DEFAULT_DERIVATIVE_FILTER_N',
    'SimcGains',
    'PidDesign',
    'simc_series_pid',
    'design_pid',
    'pidf_controller',
    'ROBUST_PIDF',
    'ROBUST_RISE_TIME_S',
    'ROBUST_LOOP_RATE_HZ',
]


@dataclass(frozen=True)
class SimcGains:
    """Series PID gains: ``Kc (tau_I s + 1)/(tau_I s) (tau_D s + 1)``."""

    kc: float
    tau_i_s: float
    tau_d_s: float


def simc_series_pid(
    *,
    gain: float,
    tau1_s: float,
    tau2_s: float,
    tau_c_s: float,
    theta_s: float = 0.0,
    integral_rule: Literal['tau1', 'simc'] = 'tau1',
) -> SimcGains:
    """SIMC series PID for ``gain e^{-theta s} / ((tau1 s + 1)(tau2 s + 1))`` (Skogestad 2003, eq.
    for 'second-order').

    Parameters
    ----------
    gain, tau1_s, tau2_s : float, keyword-only
        Plant gain and time constants (tau1 >= tau2).
    tau_c_s : float, keyword-only
        Desired closed-loop time constant (the single tuning input).
    theta_s : float, keyword-only
        Effective dead time.
    integral_rule : {'tau1', 'simc'}, keyword-only
        ``'tau1'``: ``tau_I = tau1`` (what the paper uses); ``'simc'``: ``tau_I = min(tau1, 4
        (tau_c + theta))``.
    """
    for name, value in (
        ('gain', gain),
        ('tau1_s', tau1_s),
        ('tau2_s', tau2_s),
        ('tau_c_s', tau_c_s),
    ):
        if not (np.isfinite(value) and value > 0):
            raise SynthesisError(f'{name} must be finite and > 0, got {value!r}')
    if not (np.isfinite(theta_s) and theta_s >= 0):
        raise SynthesisError(f'theta_s must be finite and >= 0, got {theta_s!r}')
    kc = tau1_s / (gain * (tau_c_s + theta_s))
    if integral_rule == 'tau1':
        tau_i = tau1_s
    elif integral_rule == 'simc':
        tau_i = min(tau1_s, 4.0 * (tau_c_s + theta_s))
    else:
        raise SynthesisError(f"integral_rule must be 'tau1' or 'simc', got {integral_rule!r}")
    return SimcGains(kc=kc, tau_i_s=tau_i, tau_d_s=tau2_s)


@dataclass(frozen=True)
class PidDesign:
    """The PID-based law: gains, filter, decoupler and its continuous state-space form.

    Attributes
    ----------
    gains : SimcGains
    tau_c_s, derivative_filter_n : float
        Tuning inputs.
    tau_f_s : float
        Derivative filter time constant tau_D / N.
    decoupler : ndarray, shape (3, 3)
        G(0)^-1 (V per m, m, rad).
    controller : control.StateSpace
        ``u = G(0)^-1 D(s) e``, error (SI) -> volts about the bias, 6 states (x_I, x_F per axis).
    axis_controller : control.StateSpace
        D(s) of one axis (2 states).
    order : int
        States of one axis law (2).
    """

    gains: SimcGains
    tau_c_s: float
    derivative_filter_n: float
    tau_f_s: float
    decoupler: NDArray[np.float64]
    controller: control.StateSpace
    axis_controller: control.StateSpace
    order: int


def design_pid(
    *,
    params: PlantParameters | None = None,
    tau_c_s: float = DEFAULT_TAU_C_S,
    derivative_filter_n: float = DEFAULT_DERIVATIVE_FILTER_N,
    integral_rule: Literal['tau1', 'simc'] = 'tau1',
    theta_s: float = 0.0,
) -> PidDesign:
    """Design the PID-based law from the plant's own numbers (module docstring).

    ``tau0 = 1/wn`` of the decoupled plant gives ``tau1 = tau2 = tau0`` and ``k = 1``; ``theta_s``
    is SIMC's dead time (0 in the paper; the delay-designed ``pid_d1`` sets it to the loop's
    delay).
    """
    p = params if params is not None else PlantParameters()
    if not (np.isfinite(derivative_filter_n) and derivative_filter_n > 1.0):
        raise SynthesisError(
            f'derivative_filter_n must be finite and > 1, got {derivative_filter_n!r}'
        )
    tau0 = 1.0 / p.natural_frequency_rad_s
    gains = simc_series_pid(
        gain=1.0,
        tau1_s=tau0,
        tau2_s=tau0,
        tau_c_s=tau_c_s,
        theta_s=theta_s,
        integral_rule=integral_rule,
    )
    kc, ti, td = gains.kc, gains.tau_i_s, gains.tau_d_s
    tf_ = td / derivative_filter_n
    r_f = -kc * tf_ * (1.0 - ti / tf_) * (1.0 - td / tf_) / ti
    axis = control.ss(
        [[0.0, 0.0], [0.0, -1.0 / tf_]],
        [[1.0], [1.0 / tf_]],
        [[kc / ti, r_f]],
        [[kc * derivative_filter_n]],
    )
    decoupler = np.asarray(np.linalg.inv(p.dc_gain), dtype=np.float64)
    a = scipy.linalg.block_diag(*[np.asarray(axis.A)] * 3)
    b = scipy.linalg.block_diag(*[np.asarray(axis.B)] * 3)
    c = decoupler @ scipy.linalg.block_diag(*[np.asarray(axis.C)] * 3)
    d = decoupler * float(np.asarray(axis.D)[0, 0])
    return PidDesign(
        gains=gains,
        tau_c_s=tau_c_s,
        derivative_filter_n=derivative_filter_n,
        tau_f_s=tf_,
        decoupler=decoupler,
        controller=control.ss(a, b, c, d),
        axis_controller=axis,
        order=2,
    )


def pidf_controller(
    params: PlantParameters, *, kp: float, ki: float, kd: float, tf_s: float
) -> control.StateSpace:
    """Decoupled parallel PIDF ``u = G(0)^-1 (kp + ki/s + kd s/(tf s + 1)) e`` (continuous, 2
    states per axis).

    Raises
    ------
    SynthesisError
        If a gain is negative or not finite, or ``tf_s <= 0``.
    """
    for name, value in (('kp', kp), ('ki', ki), ('kd', kd)):
        if not (np.isfinite(value) and value >= 0):
            raise SynthesisError(f'PIDF gain {name} must be finite and >= 0, got {value!r}')
    if not (np.isfinite(tf_s) and tf_s > 0):
        raise SynthesisError(f'PIDF filter time tf_s must be > 0, got {tf_s!r}')
    # kp + ki/s + kd s/(tf s + 1) = ((kd + kp tf) s^2 + (kp + ki tf) s + ki) / (tf s^2 + s)
    axis = control.ss(control.tf([kd + kp * tf_s, kp + ki * tf_s, ki], [tf_s, 1.0, 0.0]))
    decoupler = np.linalg.inv(params.dc_gain)
    a = scipy.linalg.block_diag(*[np.asarray(axis.A)] * 3)
    b = scipy.linalg.block_diag(*[np.asarray(axis.B)] * 3)
    c = decoupler @ scipy.linalg.block_diag(*[np.asarray(axis.C)] * 3)
    d = decoupler * float(np.asarray(axis.D)[0, 0])
    return control.ss(a, b, c, d)
