"""Robustness of the sampled loops: margins, plant perturbations, extra delay.

Everything here works on the **discrete** loop at the loop rate: the plant discretised with the
exact ZOH of :func:`simulation.zoh_discretise` and the runtime law (a, b, c, d).

Closed loop assembled by hand (zero computation delay, ``m`` extra samples of delay)::

    plant  x_p[k+1] = A_d x_p + B_d u_applied[k],   y = C x_p,   e = r - y
    law    x_c[k+1] = a x_c + b e,                  u[k] = c x_c + d e
    m = 0: u_applied[k] = u[k];   m >= 1: delay line q_1[k+1] = u[k], q_{j+1}[k+1] = q_j[k], u_applied = q_m

Margins are **loop-at-a-time at the plant input** (one piezo channel broken, the other two closed),
from the frequency response on a grid up to the Nyquist frequency, ``F(z) = K(z) G_d(z)``:

.. math:: l_i = F_{ii} - F_{i,o} (I + F_{oo})^{-1} F_{o,i}

gain margin ``1/|l_i|`` at the phase crossovers (``l_i`` real negative), phase margin ``180 + arg
l_i`` at the gain crossovers (``|l_i| = 1``), balanced disk margin (skew 0) ``alpha = 2 / max |(1 -
l_i)/(1 + l_i)|`` with disk gain margin ``(1 + alpha/2)/(1 - alpha/2)`` and disk phase margin ``2
atan(alpha/2)`` (Seiler, Packard & Gahinet 2020). The smallest value over the three channels is
reported.
"""  # noqa: E501

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.runtime import DiscreteLaw
from micro_platform_control.plant import PlantParameters, state_space_model
from micro_platform_control.simulation import zoh_discretise

__all__ = [
    'Margins',
    'discrete_plant',
    'discrete_closed_loop_matrix',
    'closed_loop_matrix',
    'nominal_loop_radius',
    'spectral_radius',
    'loop_at_a_time',
    'margins_from_return_ratio',
    'loop_margins',
]


@dataclass(frozen=True)
class Margins:
    """Stability margins of one loop (or the worst over channels).

    Attributes
    ----------
    gain_margin_db : float or None
        None when there is no phase crossover below Nyquist (infinite gain margin).
    phase_margin_deg : float or None
        None when ``|l|`` never crosses 1.
    crossover_rad_s : float or None
        Gain crossover frequency of the worst phase margin.
    delay_margin_s : float or None
        Phase margin / crossover frequency.
    disk_margin : float
        Balanced disk margin alpha.
    disk_gain_margin_db, disk_phase_margin_deg : float
    """

    gain_margin_db: float | None
    phase_margin_deg: float | None
    crossover_rad_s: float | None
    delay_margin_s: float | None
    disk_margin: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float

    def as_dict(self) -> dict[str, float | None]:
        """JSON-ready dict."""
        return dict(self.__dict__)


def discrete_plant(params: PlantParameters, dt_s: float) -> tuple[NDArray, NDArray, NDArray]:
    """ZOH plant ``(A_d, B_d, C)`` exactly as :class:`simulation.PlantSimulator` uses it."""
    sys = state_space_model(params)
    ad, bd = zoh_discretise(np.asarray(sys.A), np.asarray(sys.B), dt_s)
    return ad, bd, np.asarray(sys.C)


def discrete_closed_loop_matrix(
    law: DiscreteLaw, params: PlantParameters, *, delay_samples: int = 0
) -> NDArray:
    """State matrix of the sampled loop of the module docstring, states ``[x_p, x_c,
    q_1..q_m]``."""
    ad, bd, cp = discrete_plant(params, law.dt_s)
    return closed_loop_matrix(law, ad, bd, cp, delay_samples=delay_samples)


def closed_loop_matrix(
    law: DiscreteLaw, ad: NDArray, bd: NDArray, cp: NDArray, *, delay_samples: int = 0
) -> NDArray:
    """The same for any discrete plant ``(ad, bd, cp)`` (e.g. one with different legs)."""
    a, b, c, d = law.a, law.b, law.c, law.d
    n_p, n_c, m = ad.shape[0], a.shape[0], int(delay_samples)
    n = n_p + n_c + 3 * m
    acl = np.zeros((n, n))
    ip, ic = slice(0, n_p), slice(n_p, n_p + n_c)
    acl[ic, ip] = -b @ cp
    acl[ic, ic] = a
    if m == 0:
        acl[ip, ip] = ad - bd @ d @ cp
        acl[ip, ic] = bd @ c
    else:
        acl[ip, ip] = ad
        q = [slice(n_p + n_c + 3 * j, n_p + n_c + 3 * (j + 1)) for j in range(m)]
        acl[ip, q[-1]] = bd
        acl[q[0], ip] = -d @ cp
        acl[q[0], ic] = c
        for j in range(m - 1):
            acl[q[j + 1], q[j]] = np.eye(3)
    return acl


def nominal_loop_radius(
    law: DiscreteLaw, params: PlantParameters | None = None, *, delay_samples: int = 0
) -> float:
    """Spectral radius of the sampled loop of ``law`` on ``params`` (nominal by default); < 1 means
    stable."""
    p = params if params is not None else PlantParameters()
    return spectral_radius(discrete_closed_loop_matrix(law, p, delay_samples=delay_samples))


def spectral_radius(matrix: NDArray) -> float:
    """Largest eigenvalue modulus (the sampled loop is stable iff < 1)."""
    return float(np.max(np.abs(np.linalg.eigvals(matrix)))) if matrix.size else 0.0


def _freq_response(a: NDArray, b: NDArray, c: NDArray, d: NDArray, z: NDArray) -> NDArray:
    """``C (z I - A)^-1 B + D`` for each z (shape (len(z), p, m))."""
    n = a.shape[0]
    eye = np.eye(n)
    out = np.empty((z.size, c.shape[0], b.shape[1]), dtype=complex)
    for i, zi in enumerate(z):
        out[i] = c @ np.linalg.solve(zi * eye - a, b) + d
    return out


def loop_at_a_time(
    law: DiscreteLaw, params: PlantParameters, omega_rad_s: NDArray, *, delay_samples: int = 0
) -> NDArray:
    """Return ratios ``l_i(e^{j omega T})`` at the plant input, shape (len(omega), 3) (module
    docstring).

    ``delay_samples`` whole samples of computation delay are part of the loop (``K z^-d``).
    """
    ad, bd, cp = discrete_plant(params, law.dt_s)
    z = np.exp(1j * np.asarray(omega_rad_s) * law.dt_s)
    g = _freq_response(ad, bd, cp, np.zeros((3, 3)), z)
    k = _freq_response(law.a, law.b, law.c, law.d, z) * (z ** (-int(delay_samples)))[:, None, None]
    f = k @ g
    ratios = np.empty((z.size, 3), dtype=complex)
    for i in range(3):
        o = [j for j in range(3) if j != i]
        f_oo = f[:, o][:, :, o]
        f_io = f[:, i, o][:, None, :]
        f_oi = f[:, o, i][:, :, None]
        closed = np.linalg.solve(np.eye(2)[None] + f_oo, f_oi)
        ratios[:, i] = f[:, i, i] - (f_io @ closed)[:, 0, 0]
    return ratios


def margins_from_return_ratio(ratio: NDArray, omega_rad_s: NDArray) -> Margins:
    """Classical and disk margins of one SISO return ratio sampled on an increasing grid (module
    docstring)."""
    w = np.asarray(omega_rad_s, dtype=float)
    ratio_l = np.asarray(ratio)  # the return ratio L(e^{jwT}) on the grid
    gms = []
    im = ratio_l.imag
    for k in np.flatnonzero(np.sign(im[:-1]) != np.sign(im[1:])):
        frac = im[k] / (im[k] - im[k + 1])
        val = ratio_l[k] + frac * (ratio_l[k + 1] - ratio_l[k])
        if val.real < 0:
            gms.append(-20.0 * np.log10(abs(val.real)))
    mag = np.abs(ratio_l)
    pms, wcs = [], []
    logm = np.log(mag)
    for k in np.flatnonzero(np.sign(logm[:-1]) != np.sign(logm[1:])):
        frac = logm[k] / (logm[k] - logm[k + 1])
        val = ratio_l[k] + frac * (ratio_l[k + 1] - ratio_l[k])
        pms.append(float(np.degrees(np.angle(val)) % 360.0 - 180.0))
        wcs.append(float(w[k] + frac * (w[k + 1] - w[k])))
    pm: float | None = None
    wc: float | None = None
    delay: float | None = None
    if pms:
        i = int(np.argmin(pms))
        pm, wc = pms[i], wcs[i]
        delay = float(np.radians(pm) / wc) if wc > 0 else None
    worst = float(np.max(np.abs((1.0 - ratio_l) / (1.0 + ratio_l))))
    alpha = 2.0 / worst
    if alpha < 2.0:
        dgm = float(20.0 * np.log10((1.0 + alpha / 2.0) / (1.0 - alpha / 2.0)))
    else:
        dgm = float('inf')
    dpm = float(np.degrees(2.0 * np.arctan(alpha / 2.0)))
    return Margins(
        gain_margin_db=float(min(gms)) if gms else None,
        phase_margin_deg=pm,
        crossover_rad_s=wc,
        delay_margin_s=delay,
        disk_margin=alpha,
        disk_gain_margin_db=dgm,
        disk_phase_margin_deg=dpm,
    )


def loop_margins(
    law: DiscreteLaw,
    params: PlantParameters | None = None,
    *,
    n_points: int = 4000,
    delay_samples: int = 0,
) -> Margins:
    """Worst loop-at-a-time margins over the three plant-input channels (grid 0.1 rad/s .. 0.999
    Nyquist), with ``delay_samples`` of computation delay in the loop."""
    p = params if params is not None else PlantParameters()
    omega = np.logspace(-1, np.log10(0.999 * np.pi / law.dt_s), n_points)
    ratios = loop_at_a_time(law, p, omega, delay_samples=delay_samples)
    per_channel = [margins_from_return_ratio(ratios[:, i], omega) for i in range(3)]

    def worst(values: list[float | None]) -> float | None:
        finite = [v for v in values if v is not None]
        return min(finite) if finite else None

    def phase_margin_or_inf(i: int) -> float:
        pm = per_channel[i].phase_margin_deg
        return float(np.inf) if pm is None else pm

    pm_channel = min(range(3), key=phase_margin_or_inf)
    return Margins(
        gain_margin_db=worst([m.gain_margin_db for m in per_channel]),
        phase_margin_deg=per_channel[pm_channel].phase_margin_deg,
        crossover_rad_s=per_channel[pm_channel].crossover_rad_s,
        delay_margin_s=worst([m.delay_margin_s for m in per_channel]),
        disk_margin=min(m.disk_margin for m in per_channel),
        disk_gain_margin_db=min(m.disk_gain_margin_db for m in per_channel),
        disk_phase_margin_deg=min(m.disk_phase_margin_deg for m in per_channel),
    )
