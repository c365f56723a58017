"""The discrete runtime controller used by the fine_controller node and by every simulation.

One law is a discrete state-space system on the error ``e = reference - measurement`` (m, m, rad),
and, for two-degree-of-freedom laws, on the reference ``r`` itself::

    x[k+1] = a x[k] + b e[k] + b_ref r[k] + L (v_sat[k] - v[k])   (L: anti-windup, no effect when unsaturated)
    u[k]   = c x[k] + d e[k] + d_ref r[k]                         (volts about the bias)
    v[k]   = voltage_bias + u[k],   v_sat[k] = clip(v[k], voltage_min, voltage_max)

The measurement enters only through ``e``, so ``(a, b, c, d)`` alone is the feedback law: margins
and closed-loop stability do not depend on ``b_ref, d_ref`` (the reference path is outside the
loop).

Discretisation (:func:`discretise`): exact zero-order hold of the continuous law, ``a = e^{A T}``,
``b = int_0^T e^{A t} dt B``, ``c = C``, ``d = D`` at ``T = 1/loop_rate``. ZOH (step invariance)
rather than Tustin, because the synthesised laws have poles far beyond the Nyquist frequency
(H-infinity: -2.8e4 +/- 2.7e4j and -1.5e6 rad/s at 1 kHz, Nyquist 3142 rad/s): ZOH maps them to z ~
0 (harmless), Tustin to z ~ -0.9 .. -1 (a controller ringing at Nyquist).

Anti-windup (every law, one rule): back-calculation generalised to a state-space law (the
controller in observer form, Astrom & Wittenmark, *Computer-Controlled Systems*). The state is
corrected with the difference between the applied (saturated) and the computed voltage through ``L
= (dt/T_t) M``, where ``c M = I`` and the columns of M lie in the law's slowest invariant subspace
(:func:`default_antiwindup_gain`): while saturated the slow modes (integrators) are pulled back so
that the output approaches the applied voltage by ``dt/T_t`` of the excess per sample, exactly the
PID rule ``x_I' = K_i e + (u_sat - u)/T_t``. Default tracking time ``T_t = 4.48 ms = sqrt(tau_I
tau_D)`` of the paper's PID (Astrom's rule of thumb); unsaturated, L has no effect.

Bumpless switching (:meth:`RuntimeController.switch`): the new law's state is set at its first step
so that its output equals the last applied voltage: ``x = S (c S)^+ (v_last - bias - d e)`` where
the columns of S span the law's slowest invariant subspace (at least 3 modes; for the PID these are
the integrators, the classical bumpless integrator initialisation). ``c S`` has full row rank for
every law here, so the first output is exact. A law with a reference path first sets the states
that remember the reference to their steady value for the present reference, ``x_r = ref_init r``
(a steady reference history: no feedforward kick), then solves the rest the same way: ``x =
ref_init r + S (c S)^+ (v_last - bias - d e - d_ref r - c ref_init r)``. Such a law is initialised
this way after :meth:`RuntimeController.reset` too (at the bias).

Bad input: a non-finite reference or measurement makes :meth:`RuntimeController.step` return
:meth:`hold` (the last applied voltage), leave the state untouched and count it in
``rejected_count``; an input of the wrong length raises :class:`InvalidInputError`. The output is
always finite and inside the limits.

:meth:`RuntimeController.step` allocates no arrays: it works in preallocated buffers and returns
one of them (``out``), which the next call overwrites; copy it to keep it.
"""  # noqa: E501

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import control
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from micro_platform_control.control.defaults import DEFAULT_TRACKING_TIME_S
from micro_platform_control.errors import ControllerError, InvalidInputError
from micro_platform_control.simulation import zoh_discretise

__all__ = [
    'DEFAULT_TRACKING_TIME_S',
    'DiscreteLaw',
    'discretise',
    'discrete_law',
    'default_antiwindup_gain',
    'slow_subspace_initialiser',
    'RuntimeController',
]


def _frozen(
    m: NDArray[np.float64] | Sequence, shape: tuple[int, int], what: str
) -> NDArray[np.float64]:
    arr = np.array(m, dtype=float, order='C', copy=True)
    if arr.ndim == 1 and shape[1] == 0:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise ControllerError(f'law matrix {what} must have shape {shape}, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ControllerError(f'law matrix {what} holds non-finite entries')
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class DiscreteLaw:
    """One discrete state-space law on the error, at a fixed sample time.

    ``x[k+1] = a x[k] + b e[k]``, ``u[k] = c x[k] + d e[k]``; ``e = reference - measurement`` (3,)
    in SI, ``u`` in volts about the bias.

    Attributes
    ----------
    name : str
    a, b, c, d : ndarray
        Shapes (n, n), (n, 3), (3, n), (3, 3); stored read-only.
    dt_s : float
        Sample time (s).
    antiwindup_gain : ndarray or None
        L, shape (n, 3); None: :func:`default_antiwindup_gain` is used.
    info : dict
        Free-form design data (order, gamma, variant...), not used at run time.
    b_ref, d_ref : ndarray or None
        Reference path of a two-degree-of-freedom law, shapes (n, 3) and (3, 3); both or neither.
    ref_init : ndarray or None
        (n, 3): the state for a steady reference r is ``ref_init r`` (plus whatever matches the
        output); default zeros.
    """

    name: str
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]
    d: NDArray[np.float64]
    dt_s: float
    antiwindup_gain: NDArray[np.float64] | None = None
    info: Mapping[str, object] = field(default_factory=dict, compare=False)
    b_ref: NDArray[np.float64] | None = None
    d_ref: NDArray[np.float64] | None = None
    ref_init: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        """Validate shapes, finiteness and the sample time; store read-only copies."""
        if not (
            isinstance(self.dt_s, (int, float)) and math.isfinite(self.dt_s) and self.dt_s > 0
        ):
            raise ControllerError(
                f'law {self.name!r}: dt_s must be finite and > 0, got {self.dt_s!r}'
            )
        a = np.asarray(self.a, dtype=float)
        n = a.shape[0] if a.ndim == 2 else -1
        if a.ndim != 2 or a.shape != (n, n):
            raise ControllerError(f'law {self.name!r}: a must be square, got shape {a.shape}')
        object.__setattr__(self, 'a', _frozen(a, (n, n), 'a'))
        object.__setattr__(self, 'b', _frozen(self.b, (n, 3), 'b'))
        object.__setattr__(self, 'c', _frozen(self.c, (3, n), 'c'))
        object.__setattr__(self, 'd', _frozen(self.d, (3, 3), 'd'))
        if self.antiwindup_gain is not None:
            object.__setattr__(
                self, 'antiwindup_gain', _frozen(self.antiwindup_gain, (n, 3), 'antiwindup_gain')
            )
        if (self.b_ref is None) != (self.d_ref is None):
            raise ControllerError(
                f'law {self.name!r}: b_ref and d_ref come together (a reference path needs both)'
            )
        if self.b_ref is not None:
            object.__setattr__(self, 'b_ref', _frozen(self.b_ref, (n, 3), 'b_ref'))
            assert self.d_ref is not None  # checked just above: they come together
            object.__setattr__(self, 'd_ref', _frozen(self.d_ref, (3, 3), 'd_ref'))
            init = np.zeros((n, 3)) if self.ref_init is None else self.ref_init
            object.__setattr__(self, 'ref_init', _frozen(init, (n, 3), 'ref_init'))
        elif self.ref_init is not None:
            raise ControllerError(
                f'law {self.name!r}: ref_init needs a reference path (b_ref, d_ref)'
            )

    @property
    def has_reference_path(self) -> bool:
        """True for a two-degree-of-freedom law (b_ref, d_ref set)."""
        return self.b_ref is not None

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return int(self.a.shape[0])

    def as_statespace(self) -> control.StateSpace:
        """The law as a discrete python-control system (without anti-windup)."""
        return control.ss(self.a, self.b, self.c, self.d, self.dt_s)


def discretise(
    sys: control.StateSpace,
    *,
    name: str,
    dt_s: float,
    info: Mapping[str, object] | None = None,
    tracking_time_s: float = DEFAULT_TRACKING_TIME_S,
) -> DiscreteLaw:
    """Exact ZOH discretisation of a continuous 3x3 law (module docstring) with its anti-windup
    gain."""
    a, b = zoh_discretise(np.asarray(sys.A, dtype=float), np.asarray(sys.B, dtype=float), dt_s)
    c, d = np.asarray(sys.C, dtype=float), np.asarray(sys.D, dtype=float)
    gain = default_antiwindup_gain(a, c, dt_s=dt_s, tracking_time_s=tracking_time_s)
    return DiscreteLaw(
        name=name,
        a=a,
        b=b,
        c=c,
        d=d,
        dt_s=float(dt_s),
        antiwindup_gain=gain,
        info=dict(info or {}),
    )


def discrete_law(
    sys: control.StateSpace,
    *,
    name: str,
    info: Mapping[str, object] | None = None,
    tracking_time_s: float = DEFAULT_TRACKING_TIME_S,
) -> DiscreteLaw:
    """A law designed in discrete time (``sys.dt > 0``) as it is, with its anti-windup gain."""
    if not sys.dt or sys.dt is True:
        raise ControllerError(
            f'law {name!r}: discrete_law needs a discrete system with a numeric dt, '
            f'got dt={sys.dt!r}'
        )
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    gain = default_antiwindup_gain(a, c, dt_s=float(sys.dt), tracking_time_s=tracking_time_s)
    return DiscreteLaw(
        name=name,
        a=a,
        b=b,
        c=c,
        d=d,
        dt_s=float(sys.dt),
        antiwindup_gain=gain,
        info=dict(info or {}),
    )


def default_antiwindup_gain(
    a: NDArray[np.float64],
    c: NDArray[np.float64],
    *,
    dt_s: float,
    tracking_time_s: float = DEFAULT_TRACKING_TIME_S,
) -> NDArray[np.float64]:
    """Back-calculation gain ``L = (dt/T_t) M`` with M from :func:`slow_subspace_initialiser` (``c
    M = I``).

    The correction ``L (v_sat - v)`` moves the law's slow modes (the integrators of the PID, the
    -0.01 rad/s poles of the H2/H-infinity laws) so that the output approaches the applied voltage
    by a fraction ``dt/T_t`` of the excess per sample: the discrete form of the classical
    back-calculation ``x_I' = K_i e + (u_sat - u)/T_t``. In Schur coordinates ``a - L c`` is block
    triangular with the slow eigenvalues shifted by ``-dt/T_t`` and the fast ones unchanged, so it
    is stable for ``0 < dt/T_t <= 1``.

    Raises
    ------
    ControllerError
        If ``tracking_time_s`` is not > 0 or ``a - L c`` is not stable.
    """
    if not (math.isfinite(tracking_time_s) and tracking_time_s > 0):
        raise ControllerError(
            f'anti-windup tracking_time_s must be finite and > 0, got {tracking_time_s!r}'
        )
    ratio = min(1.0, dt_s / tracking_time_s)
    gain = ratio * slow_subspace_initialiser(a, c)
    radius = float(np.max(np.abs(np.linalg.eigvals(a - gain @ c))))
    if not radius < 1.0:
        raise ControllerError(
            f'anti-windup observer a - L c is not stable (spectral radius {radius:.6f}); '
            'choose another tracking_time_s'
        )
    return gain


def slow_subspace_initialiser(
    a: NDArray[np.float64], c: NDArray[np.float64]
) -> NDArray[np.float64]:
    """M such that ``x = M w`` gives ``c x = w`` with x in the slowest invariant subspace of ``a``
    (n x 3).

    The subspace is spanned by the leading Schur vectors of the eigenvalues of largest modulus (at
    least 3, more if a complex pair or a tie straddles the cut). Falls back to the minimum-norm
    ``c^+`` if ``c S`` loses rank.
    """
    n = a.shape[0]
    moduli = np.sort(np.abs(np.linalg.eigvals(a)))[::-1]
    if n <= 3:
        return np.asarray(np.linalg.pinv(c), dtype=np.float64)
    cut = moduli[2] * (1.0 - 1e-9)
    _, z, sdim = scipy.linalg.schur(
        a, output='real', sort=lambda re, im: math.hypot(re, im) >= cut
    )
    s = z[:, : max(sdim, 3)]
    cs = c @ s
    if np.linalg.matrix_rank(cs) < 3:
        return np.asarray(np.linalg.pinv(c), dtype=np.float64)
    return np.asarray(s @ np.linalg.pinv(cs), dtype=np.float64)


class _LawBuffers:
    """Per-law arrays the step works in (no allocation at run time)."""

    __slots__ = (
        'law',
        'a',
        'b',
        'c',
        'd',
        'gain',
        'init',
        'x',
        'x_next',
        'tmp_n',
        'b_ref',
        'd_ref',
        'ref_init',
        'has_ref',
    )

    def __init__(self, law: DiscreteLaw) -> None:
        self.law = law
        self.a, self.b, self.c, self.d = law.a, law.b, law.c, law.d
        gain = law.antiwindup_gain
        if gain is None:
            gain = default_antiwindup_gain(law.a, law.c, dt_s=law.dt_s)
        self.gain = np.ascontiguousarray(gain)
        self.init = np.ascontiguousarray(slow_subspace_initialiser(law.a, law.c))
        n = law.n_states
        self.x = np.zeros(n)
        self.x_next = np.zeros(n)
        self.tmp_n = np.zeros(n)
        self.has_ref = law.has_reference_path
        # without a reference path these are never read (has_ref is False); zeros keep them typed
        # as arrays
        self.b_ref = law.b_ref if law.b_ref is not None else np.zeros((n, 3))
        self.d_ref = law.d_ref if law.d_ref is not None else np.zeros((3, 3))
        self.ref_init = law.ref_init if law.ref_init is not None else np.zeros((n, 3))


class RuntimeController:
    """Runs one of several discrete laws with bias, saturation, anti-windup and bumpless switching.

    Parameters
    ----------
    laws : mapping of str to DiscreteLaw
        The laws to choose from (all with the same ``dt_s``).
    active : str, keyword-only
        Name of the law in use from the start.
    voltage_bias, voltage_min, voltage_max : float, keyword-only
        Operating-point voltage and the output limits (V).

    Raises
    ------
    ControllerError
        On an empty mapping, an unknown ``active``, mixed sample times, or limits that are not
        finite with ``voltage_min <= voltage_bias <= voltage_max`` and ``voltage_min <
        voltage_max``.
    """

    def __init__(
        self,
        laws: Mapping[str, DiscreteLaw],
        *,
        active: str,
        voltage_bias: float = 5.0,
        voltage_min: float = 0.0,
        voltage_max: float = 10.0,
    ) -> None:
        if not laws:
            raise ControllerError('RuntimeController needs at least one law')
        for value, what in (
            (voltage_bias, 'voltage_bias'),
            (voltage_min, 'voltage_min'),
            (voltage_max, 'voltage_max'),
        ):
            if not math.isfinite(value):
                raise ControllerError(f'{what} must be finite, got {value!r}')
        if not (voltage_min < voltage_max and voltage_min <= voltage_bias <= voltage_max):
            raise ControllerError(
                f'need voltage_min < voltage_max and the bias inside: got min={voltage_min}, '
                f'bias={voltage_bias}, max={voltage_max}'
            )
        dts = {float(law.dt_s) for law in laws.values()}
        if len(dts) != 1:
            raise ControllerError(f'all laws must share one sample time, got {sorted(dts)}')
        self.dt_s = dts.pop()
        self.voltage_bias = float(voltage_bias)
        self.voltage_min = float(voltage_min)
        self.voltage_max = float(voltage_max)
        self._laws = {name: _LawBuffers(law) for name, law in laws.items()}
        if active not in self._laws:
            raise ControllerError(f'unknown control law {active!r}; known: {sorted(self._laws)}')
        self._active = active
        self._buf = self._laws[active]
        self._e = np.zeros(3)
        self._r = np.zeros(3)
        self._u = np.zeros(3)
        self._tmp3 = np.zeros(3)
        self._excess = np.zeros(3)
        self.out = np.zeros(3)
        self._last = np.zeros(3)
        self.saturation_count = 0
        self.rejected_count = 0
        self.reset()

    # -- state ------------------------------------------------------------------------------------
    @property
    def active(self) -> str:
        """Name of the law in use."""
        return self._active

    @property
    def laws(self) -> tuple[str, ...]:
        """Names of the laws this controller can switch to."""
        return tuple(self._laws)

    @property
    def last_output(self) -> NDArray[np.float64]:
        """Last applied voltages (absolute V), a copy."""
        return self._last.copy()

    @property
    def state(self) -> NDArray[np.float64]:
        """The active law's state x[k] (a copy)."""
        return self._buf.x.copy()

    def reset(self) -> None:
        """Zero every law's state, output back to the bias, counters kept, no pending switch.

        A law with a reference path is initialised at its next step instead (steady reference
        history, output at the bias; module docstring).
        """
        for buf in self._laws.values():
            buf.x.fill(0.0)
        self._last.fill(self.voltage_bias)
        self.out.fill(self.voltage_bias)
        self._pending_init = False
        self._pending_ref_init = True

    def hold(self) -> NDArray[np.float64]:
        """The safe output while inputs are stale or invalid: the last applied volts; no
        integration."""
        self.out[:] = self._last
        return self.out

    def switch(self, name: str) -> None:
        """Make ``name`` the active law, bumplessly (module docstring). Switching to the active law
        is a no-op.

        Raises
        ------
        ControllerError
            For an unknown name (the active law is unchanged).
        """
        if name not in self._laws:
            raise ControllerError(f'unknown control law {name!r}; known: {sorted(self._laws)}')
        if name == self._active:
            return
        self._active = name
        self._buf = self._laws[name]
        self._pending_init = True

    # -- the loop ---------------------------------------------------------------------------------
    def step(
        self,
        reference: Sequence[float] | NDArray[np.float64],
        measurement: Sequence[float] | NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """One sample: error, law, bias, saturation, anti-windup. Returns absolute volts (3,),
        finite, in limits.

        The returned array is the controller's own buffer ``out``, overwritten by the next call.

        Raises
        ------
        InvalidInputError
            If ``reference`` or ``measurement`` does not have exactly 3 entries.
        """
        if len(reference) != 3 or len(measurement) != 3:
            raise InvalidInputError(
                f'reference and measurement need 3 entries (x, y, alpha), got '
                f'{len(reference)} and {len(measurement)}'
            )
        e, r = self._e, self._r
        for i in range(3):
            ref_i = float(reference[i])
            value = ref_i - float(measurement[i])
            if not math.isfinite(value):
                self.rejected_count += 1
                return self.hold()
            e[i] = value
            r[i] = ref_i
        buf = self._buf
        u = self._u
        if self._pending_init or (buf.has_ref and self._pending_ref_init):
            # bumpless: x = x_r + M (v_last - bias - d e - d_ref r - c x_r), so that the output is
            # v_last - bias
            np.dot(buf.d, e, out=self._tmp3)
            np.subtract(self._last, self.voltage_bias, out=u)
            np.subtract(u, self._tmp3, out=u)
            if buf.has_ref:
                np.dot(buf.ref_init, r, out=buf.tmp_n)
                np.dot(buf.d_ref, r, out=self._tmp3)
                np.subtract(u, self._tmp3, out=u)
                np.dot(buf.c, buf.tmp_n, out=self._tmp3)
                np.subtract(u, self._tmp3, out=u)
                np.dot(buf.init, u, out=buf.x)
                np.add(buf.x, buf.tmp_n, out=buf.x)
            else:
                np.dot(buf.init, u, out=buf.x)
            self._pending_init = False
            self._pending_ref_init = False
        np.dot(buf.c, buf.x, out=u)
        np.dot(buf.d, e, out=self._tmp3)
        np.add(u, self._tmp3, out=u)
        if buf.has_ref:
            np.dot(buf.d_ref, r, out=self._tmp3)
            np.add(u, self._tmp3, out=u)
        out, excess = self.out, self._excess
        saturated = False
        lo, hi, bias = self.voltage_min, self.voltage_max, self.voltage_bias
        for i in range(3):
            v = bias + float(u[i])
            if not math.isfinite(v):  # cannot happen with finite laws and inputs; never emit NaN
                v = float(self._last[i])
            if v > hi:
                out[i] = hi
                saturated = True
            elif v < lo:
                out[i] = lo
                saturated = True
            else:
                out[i] = v
            excess[i] = out[i] - v
        if saturated:
            self.saturation_count += 1
        # x[k+1] = a x + b e + L (v_sat - v)
        np.dot(buf.a, buf.x, out=buf.x_next)
        np.dot(buf.b, e, out=buf.tmp_n)
        np.add(buf.x_next, buf.tmp_n, out=buf.x_next)
        if buf.has_ref:
            np.dot(buf.b_ref, r, out=buf.tmp_n)
            np.add(buf.x_next, buf.tmp_n, out=buf.x_next)
        if saturated:
            np.dot(buf.gain, excess, out=buf.tmp_n)
            np.add(buf.x_next, buf.tmp_n, out=buf.x_next)
        buf.x, buf.x_next = buf.x_next, buf.x
        self._last[:] = out
        return out
