"""Identification of the fine-stage model from a sine-dwell run (paper Sec. III.C, Figs. 4-5).

Procedure, from the bag alone (no run metadata, no plan):

1. **Inputs at the pose samples**
   (:func:`~micro_platform_control.analysis.pairing.inputs_at_samples`): ``u_k`` = the voltage
   command that answered pose sample ``k`` (the one stamped ``t_k``), held over ``[t_k, t_{k+1})``;
   bags of the earlier header-less contract pair by sequence or log time (see that module). The
   bias is the median voltage. A bag cut short (a killed recorder) that lost nothing but its end
   keeps the *common prefix* of the two topics, ``min(n_pose, n_commands)`` of each, for the
   header-less commands of older bags, which are paired by sequence (:func:`common_prefix`).
2. **Segments**: samples where exactly one channel deviates from the bias by more than ``1e-6 V``
   belong to an excitation of that channel; runs of such samples separated by at most 3 quiet
   samples (a sine sample that falls on a zero crossing) form one segment; the rest gaps of the
   plan separate segments.
3. **Per segment**: the frequency is found from the input itself (zero crossings, then a
   least-squares refinement); the first ``max(2 cycles, discard_s)`` are dropped (transient), the
   rest is cut to whole cycles, and input and outputs are fitted by ``a sin(wt) + b cos(wt) + c``.
   The phasor of ``a sin + b cos`` is ``b - i a``; the frequency response point is ``H_ij = Y_i /
   U_j`` (magnitude ratio and phase, Fig. 5's diamonds).
4. **Model fit**: every pair shares one second-order denominator (the paper's assumption of
   identical legs, eqs. 7-9) and has its own static gain ``K_ij``:

   .. math:: G_{ij}(s) = K_{ij} \\frac{\\omega_n^2}{s^2 + 2 \\zeta \\omega_n s + \\omega_n^2}

   Because the recording is sampled, the points are compared with the exact zero-order-hold
   discretisation of this model at the pose sample period, times ``z^{-d}`` for an input delay of
   ``d`` whole samples: ``H_ij(e^{i w T}) = K_ij g(e^{i w T}; wn, zeta) z^{-d}``. For given (wn,
   zeta, d) the gains are linear least squares, ``K_ij = Re(sum conj(g) H_ij) / sum |g|^2``, so
   only (wn, zeta) are searched (grid, then ``scipy.optimize.least_squares``), for each d in 0..3,
   residuals scaled per output row. **Refused** (one clear line, :class:`BagError`): a recording in
   which a voltage channel was excited at fewer than 2 frequencies, or fewer than 3 frequencies in
   all (an unexcited channel has no gain to fit; a dwell cut short by the end of the bag says so).
   A segment with less than one whole cycle after its transient is left out with a warning.
5. **Uncertainty**: linearised standard errors from the Jacobian at the optimum, ``cov = s^2 (J^T
   J)^-1`` with ``s^2`` the residual variance (conditional on the gains); per gain ``s_ij^2 / sum
   |g|^2``.

The result converts to :class:`~micro_platform_control.plant.PlantParameters` via ``from_modal`` so
a later synthesis can use it.
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from micro_platform_control.analysis.pairing import PAIRINGS, inputs_at_samples
from micro_platform_control.analysis.run import RunData
from micro_platform_control.errors import BagError
from micro_platform_control.experiments import AXES
from micro_platform_control.plant import PlantParameters

__all__ = [
    'FoundSegment',
    'SysidResult',
    'PAIRINGS',
    'MIN_FREQUENCIES_PER_CHANNEL',
    'common_prefix',
    'find_dwell_segments',
    'frequency_points',
    'identify',
    'inputs_at_samples',
    'normalised_response',
    'sysid_run',
]

#: Fewest distinct frequencies at which every voltage channel must be excited (a gain and its
#: error).
MIN_FREQUENCIES_PER_CHANNEL = 2

_ACTIVE_TOL_V = 1e-6
_MAX_QUIET_SAMPLES = 3


@dataclass(frozen=True)
class FoundSegment:
    """An excitation found in the recording: channel, frequency (Hz), sample index range [start,
    stop)."""

    channel: int
    frequency_hz: float
    start: int
    stop: int


@dataclass
class SysidResult:
    """Identified model and the measured points (module docstring).

    ``measured[f, i, j]`` is the complex response of output i to input j at ``frequencies_hz[f]``
    (NaN where that pair was not excited at that frequency).
    """

    bag: str
    natural_frequency_rad_s: float
    damping_ratio: float
    dc_gain: NDArray[np.float64]
    natural_frequency_std: float
    damping_ratio_std: float
    dc_gain_std: NDArray[np.float64]
    delay_samples: int
    dt_s: float
    frequencies_hz: NDArray[np.float64]
    measured: NDArray[np.complex128]
    segments: list[FoundSegment] = field(default_factory=list)
    rms_relative_residual: float = float('nan')
    pairing: str = ''
    warnings: list[str] = field(default_factory=list)

    def model_response(self, frequencies_hz: NDArray[np.float64]) -> NDArray[np.complex128]:
        """The fitted sampled model at ``frequencies_hz``: shape (F, 3, 3)."""
        g = normalised_response(
            np.asarray(frequencies_hz, float),
            wn=self.natural_frequency_rad_s,
            zeta=self.damping_ratio,
            dt_s=self.dt_s,
            delay_samples=self.delay_samples,
        )
        return g[:, None, None] * self.dc_gain[None, :, :]

    def plant_parameters(
        self, *, mass_kg: float = 0.804, force_per_volt_n_per_v: float = 1.0
    ) -> PlantParameters:
        """The identified model as :class:`PlantParameters` (``from_modal``)."""
        return PlantParameters.from_modal(
            natural_frequency_rad_s=self.natural_frequency_rad_s,
            damping_ratio=self.damping_ratio,
            dc_gain=self.dc_gain,
            mass_kg=mass_kg,
            force_per_volt_n_per_v=force_per_volt_n_per_v,
        )

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary (SI: gains in m/V, m/V, rad/V)."""
        points = []
        for f_idx, f in enumerate(self.frequencies_hz):
            for i in range(3):
                for j in range(3):
                    h = self.measured[f_idx, i, j]
                    if np.isfinite(h):
                        points.append(
                            {
                                'frequency_hz': float(f),
                                'output': AXES[i],
                                'input': f'V{j + 1}',
                                'magnitude': float(abs(h)),
                                'phase_deg': float(np.rad2deg(np.angle(h))),
                            }
                        )
        return _finite_or_null(
            {
                'bag': self.bag,
                'natural_frequency_rad_s': self.natural_frequency_rad_s,
                'natural_frequency_std': self.natural_frequency_std,
                'damping_ratio': self.damping_ratio,
                'damping_ratio_std': self.damping_ratio_std,
                'dc_gain': self.dc_gain.tolist(),
                'dc_gain_std': self.dc_gain_std.tolist(),
                'denominator': [
                    1.0,
                    2 * self.damping_ratio * self.natural_frequency_rad_s,
                    self.natural_frequency_rad_s**2,
                ],
                'delay_samples': self.delay_samples,
                'dt_s': self.dt_s,
                'rms_relative_residual': self.rms_relative_residual,
                'pairing': self.pairing,
                'segments': [
                    {'channel': f'V{s.channel + 1}', 'frequency_hz': s.frequency_hz}
                    for s in self.segments
                ],
                'points': points,
                'warnings': list(self.warnings),
            }
        )


def _finite_or_null(value: Any) -> Any:
    """Strict JSON: every non-finite float (a standard error that could not be computed) becomes
    None."""
    if isinstance(value, dict):
        return {k: _finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_null(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


def normalised_response(
    frequencies_hz: NDArray[np.float64],
    *,
    wn: float,
    zeta: float,
    dt_s: float,
    delay_samples: int = 0,
) -> NDArray[np.complex128]:
    """``g(e^{iwT}) z^{-d}``: ZOH discretisation of ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (unit DC
    gain).

    The ZOH of ``A = [[0, 1], [-wn^2, -2 zeta wn]]``, ``B = [0, wn^2]^T`` in closed form (the fit
    evaluates this thousands of times; a general ``expm`` there is slow when BLAS threads compete):
    with ``s = -zeta wn`` and ``q = wn sqrt(zeta^2 - 1)`` (imaginary for zeta < 1),

    .. math:: A_d = e^{sT} \\left(\\cosh(qT) I + \\frac{\\sinh(qT)}{q} (A - sI)\\right), \\quad
              B_d = A^{-1} (A_d - I) B

    (Cayley-Hamilton for a 2x2 matrix; ``sinh(qT)/q -> T`` as ``q -> 0``).
    """
    a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
    sigma = -zeta * wn
    q = wn * cmath.sqrt(zeta * zeta - 1.0)
    qt = q * dt_s
    e1, e2 = (
        cmath.exp((sigma + q) * dt_s),
        cmath.exp((sigma - q) * dt_s),
    )  # e^{sT} cosh, sinh without overflow
    cosh_e = 0.5 * (e1 + e2)
    sinhc_e = (
        dt_s * cmath.exp(sigma * dt_s) * (1.0 + qt * qt / 6.0)
        if abs(qt) < 1e-6
        else 0.5 * (e1 - e2) / q
    )
    ad = (cosh_e * np.eye(2) + sinhc_e * (a - sigma * np.eye(2))).real
    bd = np.array([[-2.0 * zeta * wn * ad[0, 1] - (ad[1, 1] - 1.0)], [wn * wn * ad[0, 1]]])
    z = np.exp(1j * 2 * np.pi * np.asarray(frequencies_hz, float) * dt_s)
    # C (zI - Ad)^-1 Bd with C = [1, 0], 2x2 inverse written out
    m00, m01, m10, m11 = z - ad[0, 0], -ad[0, 1], -ad[1, 0], z - ad[1, 1]
    det = m00 * m11 - m01 * m10
    g = (m11 * bd[0, 0] - m01 * bd[1, 0]) / det
    return g * z ** (-delay_samples)


def _refine_frequency(t: NDArray[np.float64], u: NDArray[np.float64], f0: float) -> float:
    """Least-squares sine frequency near ``f0`` (residual of the linear sin/cos/const fit
    minimised)."""

    def cost(f: float) -> float:
        w = 2 * np.pi * f
        basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
        coef, *_ = np.linalg.lstsq(basis, u, rcond=None)
        return float(np.sum((u - basis @ coef) ** 2))

    res = scipy.optimize.minimize_scalar(
        cost, bounds=(0.97 * f0, 1.03 * f0), method='bounded', options={'xatol': 1e-7 * f0}
    )
    return float(res.x)


def find_dwell_segments(
    t_s: NDArray[np.float64], u: NDArray[np.float64], *, bias_v: float | None = None
) -> list[FoundSegment]:
    """Excitation segments in the held inputs (module docstring, step 2), with their
    frequencies."""
    bias = np.median(u, axis=0) if bias_v is None else np.full(3, float(bias_v))
    active = np.abs(u - bias) > _ACTIVE_TOL_V
    single = active.sum(axis=1) == 1
    channel = np.where(single, np.argmax(active, axis=1), -1)
    segments: list[FoundSegment] = []
    k, n = 0, t_s.size
    while k < n:
        if channel[k] < 0:
            k += 1
            continue
        ch, start, last = int(channel[k]), k, k
        j = k + 1
        while j < n and (
            channel[j] == ch
            or (channel[j] < 0 and not active[j].any() and j - last <= _MAX_QUIET_SAMPLES)
        ):
            if channel[j] == ch:
                last = j
            j += 1
        stop = last + 1
        k = stop
        seg_t, seg_u = t_s[start:stop], u[start:stop, ch] - bias[ch]
        if stop - start < 8:
            continue
        sign = np.signbit(seg_u)
        crossings = np.flatnonzero(sign[:-1] & ~sign[1:])  # upward zero crossings
        if crossings.size < 2:
            continue
        # interpolated crossing times
        tc = seg_t[crossings] + (seg_t[crossings + 1] - seg_t[crossings]) * (
            -seg_u[crossings] / (seg_u[crossings + 1] - seg_u[crossings])
        )
        f0 = (tc.size - 1) / (tc[-1] - tc[0])
        segments.append(FoundSegment(ch, _refine_frequency(seg_t, seg_u, f0), start, stop))
    return segments


def _phasor(t: NDArray[np.float64], y: NDArray[np.float64], w: float) -> NDArray[np.complex128]:
    """Phasor(s) of ``a sin(wt) + b cos(wt) + c`` fits to the columns of y: ``b - i a``."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return coef[1] - 1j * coef[0]


def frequency_points(
    t_s: NDArray[np.float64],
    u: NDArray[np.float64],
    pose: NDArray[np.float64],
    segments: list[FoundSegment],
    *,
    discard_s: float = 0.04,
    warnings: list[str] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.complex128]]:
    """Measured frequency-response points (module docstring, step 3): frequencies (F,), H (F, 3,
    3).

    Segments of the same channel at frequencies within 0.5 % are one frequency; points of different
    channels at such frequencies share a row. A segment too short to measure (less than one whole
    cycle, or 8 samples, after its transient) is left out, with a line in ``warnings`` if given.
    """
    rows: list[tuple[float, int, NDArray[np.complex128]]] = []
    for seg in segments:
        f = seg.frequency_hz
        t = t_s[seg.start : seg.stop]
        t_begin = t[0] + max(2.0 / f, discard_s)
        n_cycles = int(np.floor((t[-1] - t_begin) * f + 1e-9))
        keep = (t >= t_begin) & (t < t_begin + max(n_cycles, 0) / f)
        if n_cycles < 1 or keep.sum() < 8:
            if warnings is not None:
                warnings.append(
                    f'segment V{seg.channel + 1} at {f:.4g} Hz has less than one whole cycle '
                    'after '
                    'its transient (cut short?); not used'
                )
            continue
        tk = t[keep] - t[keep][0]
        w = 2 * np.pi * f
        u_ph = _phasor(tk, u[seg.start : seg.stop, seg.channel][keep], w)
        y_ph = _phasor(tk, pose[seg.start : seg.stop][keep], w)
        rows.append((f, seg.channel, y_ph / u_ph))
    freqs: list[float] = []
    for f, _, _ in sorted(rows, key=lambda r: r[0]):
        if not freqs or abs(f - freqs[-1]) > 0.005 * f:
            freqs.append(f)
    h = np.full((len(freqs), 3, 3), np.nan + 0j, dtype=complex)
    f_arr = np.asarray(freqs)
    for f, ch, resp in rows:
        idx = int(np.argmin(np.abs(f_arr - f)))
        h[idx, :, ch] = resp
    return f_arr, h


def _gains(h: NDArray[np.complex128], g: NDArray[np.complex128]) -> NDArray[np.float64]:
    """Real least-squares gains K_ij for H_ij ~ K_ij g over the measured frequencies."""
    k = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            ok = np.isfinite(h[:, i, j])
            if ok.any():
                k[i, j] = float(
                    np.real(np.sum(np.conj(g[ok]) * h[ok, i, j])) / np.sum(np.abs(g[ok]) ** 2)
                )
    return k


def identify(
    frequencies_hz: NDArray[np.float64],
    h: NDArray[np.complex128],
    *,
    dt_s: float,
    max_delay_samples: int = 3,
    bag: str = '',
) -> SysidResult:
    """Fit the shared second-order model to measured points (module docstring, steps 4-5).

    Raises
    ------
    BagError
        Fewer than three frequencies measured.
    """
    if frequencies_hz.size < 3:
        raise BagError(
            f'{bag}: sine-dwell segments at {frequencies_hz.size} frequencies found, need at '
            'least '
            '3 (is this a sine-dwell run? see analysis/sine_dwell.py)'
        )
    finite = np.isfinite(h)
    row_scale = np.array(
        [
            max(
                np.sqrt(np.nanmean(np.abs(h[:, i, j]) ** 2)) if finite[:, i, j].any() else 0.0
                for j in range(3)
            )
            for i in range(3)
        ]
    )
    row_scale = np.where(row_scale > 0, row_scale, 1.0)

    def residual(theta: NDArray[np.float64], d: int) -> NDArray[np.float64]:
        wn, zeta = np.exp(theta)
        g = normalised_response(frequencies_hz, wn=wn, zeta=zeta, dt_s=dt_s, delay_samples=d)
        k = _gains(h, g)
        r = (h - g[:, None, None] * k[None]) / row_scale[None, :, None]
        r = r[finite]
        return np.concatenate([r.real, r.imag])

    nyquist_rad_s = np.pi / dt_s
    best = None
    wn_grid = np.geomspace(2 * np.pi * 0.5, 0.9 * nyquist_rad_s, 48)
    zeta_grid = np.geomspace(0.02, 3.0, 24)
    for d in range(max_delay_samples + 1):
        costs = [
            (float(np.sum(residual(np.log([wn, z]), d) ** 2)), wn, z)
            for wn in wn_grid
            for z in zeta_grid
        ]
        c0, wn0, z0 = min(costs)
        sol = scipy.optimize.least_squares(
            residual, np.log([wn0, z0]), args=(d,), method='lm', xtol=1e-12, ftol=1e-12
        )
        cost = float(np.sum(sol.fun**2))
        if best is None or cost < best[0]:
            best = (cost, d, sol)
    assert best is not None
    cost, d, sol = best
    wn, zeta = (float(v) for v in np.exp(sol.x))
    g = normalised_response(frequencies_hz, wn=wn, zeta=zeta, dt_s=dt_s, delay_samples=d)
    k = _gains(h, g)
    m = sol.fun.size
    dof = max(m - 2 - int(np.count_nonzero(finite.any(axis=0))), 1)
    s2 = cost / dof
    jac = (
        sol.jac * np.exp(sol.x)[None, :] ** -1
    )  # d r / d(wn, zeta) from d r / d(log wn, log zeta)
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
        wn_std, zeta_std = (float(np.sqrt(max(cov[i, i], 0.0))) for i in range(2))
    except np.linalg.LinAlgError:
        wn_std = zeta_std = float('nan')
    k_std = np.full((3, 3), np.nan)
    for i in range(3):
        for j in range(3):
            ok = finite[:, i, j]
            if ok.sum() >= 2:
                e = h[ok, i, j] - k[i, j] * g[ok]
                var = float(np.sum(np.abs(e) ** 2)) / (2 * ok.sum() - 1)
                k_std[i, j] = np.sqrt(var / float(np.sum(np.abs(g[ok]) ** 2)))
    rel = float(np.sqrt(cost / max(finite.sum(), 1)))
    return SysidResult(
        bag=bag,
        natural_frequency_rad_s=wn,
        damping_ratio=zeta,
        dc_gain=k,
        natural_frequency_std=wn_std,
        damping_ratio_std=zeta_std,
        dc_gain_std=k_std,
        delay_samples=d,
        dt_s=dt_s,
        frequencies_hz=frequencies_hz,
        measured=h,
        rms_relative_residual=rel,
    )


def common_prefix(run: RunData) -> tuple[RunData, list[str]]:
    """The samples a cut-short bag holds on both topics (module docstring, step 1).

    A killed recorder stops every topic at a slightly different message, so the counts differ by
    the last few. For header-less commands (older bags, paired by sequence), when the bag was cut
    short and nothing else was lost (``run.dropped_messages == 0``: no damaged chunk, no skipped
    message, so each topic holds an unbroken prefix of what was sent), the first ``min(n_pose,
    n_commands)`` pose samples and commands are the same samples in order. Otherwise (and for
    stamped commands, which name their sample) the run is returned unchanged.
    """
    n_pose, n_volts = run.pose_t_s.size, run.volts_t_s.size
    if (
        run.volts_stamped
        or not run.truncated
        or run.dropped_messages
        or n_pose == n_volts
        or min(n_pose, n_volts) == 0
    ):
        return run, []
    n = min(n_pose, n_volts)
    cut = replace(
        run,
        pose_t_s=run.pose_t_s[:n],
        pose=run.pose[:n],
        volts_t_s=run.volts_t_s[:n],
        volts=run.volts[:n],
    )
    return cut, [
        f'{run.bag}: the bag was cut short with {n_pose} pose samples and {n_volts} voltage '
        'commands; '
        f'the first {n} of each (the common prefix) are paired'
    ]


def _check_excitation(run: RunData, h: NDArray[np.complex128]) -> None:
    """Refuse a recording that does not excite every channel at enough frequencies (module
    docstring)."""
    per_channel = [int(np.count_nonzero(np.isfinite(h[:, :, j]).any(axis=1))) for j in range(3)]
    if min(per_channel) >= MIN_FREQUENCIES_PER_CHANNEL and h.shape[0] >= 3:
        return
    found = ', '.join(f'V{j + 1} at {n}' for j, n in enumerate(per_channel))
    why = (
        '; the bag was cut short during the dwell, record the whole dwell' if run.truncated else ''
    )
    raise BagError(
        f'{run.bag}: the sine dwell excites {found} frequencies; identification needs every '
        'voltage '
        f'at {MIN_FREQUENCIES_PER_CHANNEL} or more frequencies and 3 in all{why}'
    )


def sysid_run(
    run: RunData,
    *,
    discard_s: float = 0.04,
    max_delay_samples: int = 3,
    bias_v: float | None = None,
    pairing: str = 'auto',
) -> SysidResult:
    """The whole procedure on a recorded run (needs ``pose`` and ``fine/voltage_cmd``).

    ``pairing`` of commands to samples: see
    :func:`~micro_platform_control.analysis.pairing.inputs_at_samples` (a bag cut short keeps the
    common prefix, :func:`common_prefix`); the one used and any warning are in ``result.pairing`` /
    ``result.warnings``.

    Raises
    ------
    BagError
        No voltage commands, no dwell segment, or a dwell that does not excite every channel at
        enough frequencies (module docstring, step 4).
    """
    if run.volts_t_s.size == 0:
        raise BagError(
            f'{run.bag}: no voltage commands ({run.namespace}/fine/voltage_cmd): not a sine-dwell '
            'run'
        )
    run, warnings = common_prefix(run)
    t = run.pose_t_s
    u, used, pairing_warnings = inputs_at_samples(run, pairing=pairing, bias_v=bias_v)
    warnings += pairing_warnings
    segments = find_dwell_segments(t, u, bias_v=bias_v)
    if not segments:
        raise BagError(
            f'{run.bag}: no sine-dwell segment found in {run.namespace}/fine/voltage_cmd (one '
            'channel '
            'at a time oscillating about the bias, with quiet gaps between frequencies)'
        )
    freqs, h = frequency_points(t, u, run.pose, segments, discard_s=discard_s, warnings=warnings)
    _check_excitation(run, h)
    result = identify(
        freqs, h, dt_s=run.sample_period_s, max_delay_samples=max_delay_samples, bag=run.bag
    )
    result.segments = segments
    result.pairing = used
    result.warnings = warnings
    return result
