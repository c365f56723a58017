"""One law through the step experiment on many plants at once: batched closed loop and the Index
(eq. 12).

The per-plant reference is :func:`.table2.run_law` (``closed_loop.simulate`` with a
:class:`~.runtime.RuntimeController` and a
:class:`~micro_platform_control.simulation.PlantSimulator`, then ``metrics.step_metrics`` and
``metrics.paper_index``). This module computes the same thing for N plants in one pass over the
samples, with numpy across the plants; the sequence of operations per sample is the runtime
controller's (module docstring of :mod:`.runtime`)::

    y_k = C_i x_k                         e_k = r_k - y_k
    u_k = c x_c + d e_k + d_ref r_k       v_k = clip(bias + u_k, v_min, v_max)
    x_c <- a x_c + b e_k + b_ref r_k + L (v_k - (bias + u_k))
    x_{k+1} = A_i x_k + B_i (v_{k-m} - bias)          (m extra samples of delay, bias before the first)

**Plant-independent states.** The states of the law that neither the error nor the anti-windup
correction reaches (the smallest set containing the rows where ``b`` or ``L`` is non-zero, closed
under "a state that reads a state of the set belongs to it") evolve from the reference alone: for a
two-degree-of-freedom law they are the reference register (hundreds of states for ``robust``), the
feedback part is a few states. They are simulated once; each plant carries only the rest. Every
plant starts at rest at the operating point, so the first sample's error, and with it the bumpless
initialisation of a law with a reference path, is the same for all plants.

**Metrics online.** Overshoot (running maximum of the excursion past the target) and settling time
(the last sample outside the band) are kept per plant and step while the samples pass, with exactly
the sample windows of ``run_law`` / ``step_metrics``, so no (N, samples) array is stored.

Results equal the per-plant loop up to floating-point summation order (matrix products grouped
differently): outputs agree to about 1e-15 relative, hence the same samples fall in the settling
band except for a response that touches the band edge within round-off (not seen in the tests:
Index equal to 1e-9 relative there).
"""  # noqa: E501

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.runtime import (
    DiscreteLaw,
    default_antiwindup_gain,
    slow_subspace_initialiser,
)
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import StepSchedule
from micro_platform_control.metrics import INDEX_OVERSHOOT_SCALE_PCT, INDEX_SETTLING_SCALE_S
from micro_platform_control.plant import PlantParameters, state_space_model

__all__ = ['PlantBatch', 'BatchIndex', 'batch_index', 'plant_independent_states']


@dataclass(frozen=True)
class PlantBatch:
    """N discrete plants at one sample time: ``ad`` (N, n, n), ``bd`` (N, n, 3), ``c`` (N, 3,
    n)."""

    ad: NDArray[np.float64]
    bd: NDArray[np.float64]
    c: NDArray[np.float64]
    dt_s: float

    @property
    def size(self) -> int:
        """Number of plants N."""
        return int(self.ad.shape[0])

    @classmethod
    def from_matrices(
        cls, plants: Sequence[tuple[NDArray, NDArray, NDArray]], *, dt_s: float
    ) -> PlantBatch:
        """Continuous (A, B, C) of each plant, discretised as :func:`simulation.zoh_discretise`
        does (the exponential of the augmented matrix ``[[A, B], [0, 0]] dt``), all N exponentials
        in one call."""
        import scipy.linalg

        if not (math.isfinite(dt_s) and dt_s > 0):
            raise InvalidInputError(f'dt_s must be finite and > 0, got {dt_s!r}')
        a = np.array([np.asarray(p[0], float) for p in plants])
        b = np.array([np.asarray(p[1], float) for p in plants])
        c = np.array([np.asarray(p[2], float) for p in plants])
        n, m = b.shape[1], b.shape[2]
        aug = np.zeros((a.shape[0], n + m, n + m))
        aug[:, :n, :n] = a
        aug[:, :n, n:] = b
        phi = scipy.linalg.expm(aug * dt_s)
        return cls(
            np.ascontiguousarray(phi[:, :n, :n]),
            np.ascontiguousarray(phi[:, :n, n:]),
            c,
            float(dt_s),
        )

    @classmethod
    def from_params(cls, params: Sequence[PlantParameters], *, dt_s: float) -> PlantBatch:
        """Plants given by their parameters (``state_space_model``, as :class:`PlantSimulator`
        builds them)."""
        models = [state_space_model(p) for p in params]
        return cls.from_matrices([(m.A, m.B, m.C) for m in models], dt_s=dt_s)


def plant_independent_states(law: DiscreteLaw) -> NDArray[np.bool_]:
    """Mask of the law's states that evolve from the reference alone (module docstring)."""
    gain = (
        law.antiwindup_gain
        if law.antiwindup_gain is not None
        else default_antiwindup_gain(law.a, law.c, dt_s=law.dt_s)
    )
    depends = (np.abs(law.b).sum(axis=1) > 0) | (np.abs(gain).sum(axis=1) > 0)
    reads = np.abs(law.a) > 0  # reads[i, j]: state i reads state j
    while True:
        grown = depends | (reads[:, depends].any(axis=1))
        if np.array_equal(grown, depends):
            return ~depends
        depends = grown


@dataclass(frozen=True)
class BatchIndex:
    """Per plant: the Index (inf if a step never settles), overshoot (%) and settling time (s, NaN:
    never) of the last step of each axis, shapes (N,), (N, 3), (N, 3).

    ``index_interpolated`` (N,) is the Index with each settling time taken where the error crosses
    the band, interpolated linearly between the last sample outside and the next one (at most the
    sampled settling time, and continuous in the law's parameters where the sampled one moves in
    steps of a sample: for searches).
    """

    index: NDArray[np.float64]
    overshoot_pct: NDArray[np.float64]
    settling_time_s: NDArray[np.float64]
    index_interpolated: NDArray[np.float64]

    @property
    def worst(self) -> float:
        """Largest Index over the plants."""
        return float(np.max(self.index)) if self.index.size else math.nan


def _step_windows(
    schedule: StepSchedule, t: NDArray[np.float64], dt: float
) -> list[tuple[int, float, float, float, NDArray[np.intp]]]:
    """(axis, t_cmd, initial, target, sample indices) per step, the samples ``run_law`` then
    ``step_metrics`` use (window with the 1e-9 dt tolerance, then t >= t_cmd)."""
    from micro_platform_control.control.table2 import schedule_steps

    out = []
    for axis, t_cmd, initial, target, t_end in schedule_steps(schedule):
        window = (t >= t_cmd - 1e-9 * dt) & (t < t_end - 1e-9 * dt)
        idx = np.flatnonzero(window)
        idx = idx[t[idx] >= t_cmd]
        out.append((axis, t_cmd, initial, target, idx))
    return out


def batch_index(
    law: DiscreteLaw,
    plants: PlantBatch,
    schedule: StepSchedule,
    *,
    band: float = 0.02,
    extra_delay_samples: int = 0,
    voltage_bias: float = 5.0,
    voltage_min: float = 0.0,
    voltage_max: float = 10.0,
) -> BatchIndex:
    """The step experiment of ``schedule`` with ``law`` on every plant of ``plants`` (module
    docstring).

    Raises
    ------
    InvalidInputError
        Sample times differ, a negative delay, or a band that is not > 0.
    """
    dt = law.dt_s
    if not np.isclose(dt, plants.dt_s, rtol=1e-12):
        raise InvalidInputError(
            f'law at {dt} s and plants at {plants.dt_s} s: sample times differ'
        )
    if extra_delay_samples < 0:
        raise InvalidInputError(f'extra_delay_samples must be >= 0, got {extra_delay_samples}')
    if not (math.isfinite(band) and band > 0):
        raise InvalidInputError(f'band must be > 0, got {band!r}')
    ref = schedule.reference_at_samples(dt)
    n_t, n_plants = ref.shape[0], plants.size
    t = np.arange(n_t, dtype=np.float64) * dt
    gain = (
        law.antiwindup_gain
        if law.antiwindup_gain is not None
        else default_antiwindup_gain(law.a, law.c, dt_s=dt)
    )
    free = plant_independent_states(law)
    p, f = np.flatnonzero(~free), np.flatnonzero(free)
    a_pp, a_pf, a_ff = law.a[np.ix_(p, p)], law.a[np.ix_(p, f)], law.a[np.ix_(f, f)]
    b_p, c_p, c_f, l_p = law.b[p], law.c[:, p], law.c[:, f], gain[p]
    has_ref = law.has_reference_path
    b_ref = law.b_ref if law.b_ref is not None else np.zeros_like(law.b)
    d_ref = law.d_ref if law.d_ref is not None else np.zeros((3, 3))

    # the first sample: every plant at rest, y = 0, so e_0 = r_0 and the bumpless initialisation is
    # common
    x0 = np.zeros(law.n_states)
    if has_ref:
        r0 = ref[0]
        x_r = law.ref_init @ r0
        x0 = x_r + slow_subspace_initialiser(law.a, law.c) @ (
            -(law.d @ r0) - d_ref @ r0 - law.c @ x_r
        )
    # the plant-independent part, once: its share of u and of the dependent states' update
    x_f = x0[f].copy()
    u_common = np.empty((n_t, 3))
    w_common = np.empty((n_t, p.size))
    for k in range(n_t):
        u_common[k] = c_f @ x_f + d_ref @ ref[k]
        w_common[k] = a_pf @ x_f + b_ref[p] @ ref[k]
        x_f = a_ff @ x_f + b_ref[f] @ ref[k]

    steps = _step_windows(schedule, t, dt)
    owner = np.full(n_t, -1)
    for j, (_, _, _, _, idx) in enumerate(steps):
        owner[idx] = j
    first_t = [float(t[idx[0]]) if idx.size else math.nan for *_, idx in steps]
    peak = np.full((len(steps), n_plants), -np.inf)
    last_out = np.full((len(steps), n_plants), -1)
    last_outside = np.zeros((len(steps), n_plants), bool)
    # |error| at the last sample outside the band and at the sample after it (interpolated
    # settling)
    err_out = np.zeros((len(steps), n_plants))
    err_next = np.zeros((len(steps), n_plants))

    x_c = np.tile(x0[p], (n_plants, 1))
    x_p = np.zeros((n_plants, plants.ad.shape[1]))
    line = [np.full((n_plants, 3), float(voltage_bias)) for _ in range(extra_delay_samples)]
    ad_t, bd_t, c_t = plants.ad, plants.bd, plants.c
    for k in range(n_t):
        y = np.einsum('nij,nj->ni', c_t, x_p)
        j = owner[k]
        if j >= 0:
            axis, _, initial, target, _ = steps[j]
            size = target - initial
            yy = y[:, axis]
            np.maximum(peak[j], (yy - target) * np.sign(size), out=peak[j])
            err = np.abs(yy - target)
            outside = err > band * abs(size)
            just_in = ~outside & (last_out[j] == k - 1)
            err_next[j][just_in] = err[just_in]
            last_out[j][outside] = k
            err_out[j][outside] = err[outside]
            last_outside[j] = outside
        e = ref[k] - y
        u = x_c @ c_p.T + e @ law.d.T + u_common[k]
        v = voltage_bias + u
        v_sat = np.clip(v, voltage_min, voltage_max)
        x_c = x_c @ a_pp.T + e @ b_p.T + w_common[k] + (v_sat - v) @ l_p.T
        if line:
            line.append(v_sat)
            v_sat = line.pop(0)
        x_p = np.einsum('nij,nj->ni', ad_t, x_p) + np.einsum(
            'nij,nj->ni', bd_t, v_sat - voltage_bias
        )

    overshoot = np.zeros((n_plants, 3))
    settling = np.full((n_plants, 3), np.nan)
    settling_interp = np.full((n_plants, 3), np.nan)
    have = np.zeros(3, bool)
    for j, (axis, t_cmd, initial, target, idx) in enumerate(steps):
        if idx.size == 0:
            continue
        size = abs(target - initial)
        overshoot[:, axis] = np.maximum(0.0, peak[j]) / size * 100.0
        after = np.minimum(last_out[j] + 1, n_t - 1)
        s = np.where(last_out[j] < 0, first_t[j] - t_cmd, t[after] - t_cmd)
        settling[:, axis] = np.where(last_outside[j], np.nan, s)
        # the band crossing between sample last_out and the next one (inside: err_next <= band)
        edge = band * size
        gap = np.where(last_out[j] < 0, 1.0, err_out[j] - err_next[j])
        frac = np.clip((err_out[j] - edge) / np.where(gap > 0, gap, 1.0), 0.0, 1.0)
        s_interp = np.where(
            last_out[j] < 0, first_t[j] - t_cmd, t[np.maximum(last_out[j], 0)] + frac * dt - t_cmd
        )
        settling_interp[:, axis] = np.where(last_outside[j], np.nan, s_interp)
        have[axis] = True

    def index_of(settling_s: NDArray[np.float64]) -> NDArray[np.float64]:
        if not have.all():
            return np.full(n_plants, np.inf)
        return np.asarray(
            (
                overshoot.sum(axis=1) / INDEX_OVERSHOOT_SCALE_PCT
                + np.nan_to_num(settling_s, nan=np.inf).sum(axis=1) / INDEX_SETTLING_SCALE_S
            )
            / 6.0,
            dtype=np.float64,
        )

    return BatchIndex(
        index=index_of(settling),
        overshoot_pct=overshoot,
        settling_time_s=settling,
        index_interpolated=index_of(settling_interp),
    )
