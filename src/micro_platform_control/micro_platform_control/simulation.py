"""Sampled simulation of the fine actuation plant (exact zero-order hold), with optional
non-idealities.

The continuous plant ``x' = A x + B u, y = C x`` (eq. 8) is discretised exactly for an input held
constant over each sample period ``dt_s`` (zero-order hold, ZOH):

.. math::
    \\exp\\left(\\begin{bmatrix} A & B \\\\ 0 & 0 \\end{bmatrix} dt\\right)
    = \\begin{bmatrix} A_d & B_d \\\\ 0 & I \\end{bmatrix},\\qquad
    x_{k+1} = A_d x_k + B_d u_k,\\quad y_k = C x_k.

The plant is linear about the operating point set by the coarse stage: at ``u = voltage_bias`` (all
legs) and rest, the pose is ``pose_offset``; the model acts on ``u - voltage_bias``.

Non-idealities (all off by default, all seeded from one ``seed``):

* input saturation to [voltage_min, voltage_max] (the amplifier's 0..10 V range);
* a transport delay of whole samples on the input;
* piezo hysteresis: the rate-independent Bouc-Wen model as used for piezo actuators by Low & Guo
  (1995), ``d_eff = d V - h``, ``dh = alpha d dV - beta |dV| h - gamma dV |h|`` (discretised per
  sample on the held-voltage increments, so it adds no dynamics between samples);
* sensor noise (Gaussian, per scale) and quantisation to the linear-scale resolution.

With every non-ideality off the simulated outputs equal ``control.forced_response`` of the
continuous plant under a ZOH input to round-off (tested to 1e-9 relative).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import InvalidInputError, ModelError
from micro_platform_control.plant import PlantParameters, state_space_model

__all__ = [
    'zoh_discretise',
    'BoucWenHysteresis',
    'NonIdealities',
    'PlantSimulator',
]


def zoh_discretise(
    a: NDArray[np.float64], b: NDArray[np.float64], dt_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact ZOH discretisation (matrix exponential of the augmented matrix, see module docstring).

    Parameters
    ----------
    a : ndarray, shape (n, n)
    b : ndarray, shape (n, m)
    dt_s : float
        Sample period (s), > 0.

    Returns
    -------
    (ad, bd) : tuple of ndarray
    """
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ModelError(f'dt_s must be finite and > 0, got {dt_s!r}')
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    phi = scipy.linalg.expm(aug * dt_s)
    return phi[:n, :n].copy(), phi[:n, n:].copy()


@dataclass(frozen=True)
class BoucWenHysteresis:
    """Rate-independent Bouc-Wen hysteresis per piezo (Low & Guo 1995 form, n = 1).

    ``V_eff = V - h / d`` with ``dh = alpha d dV - beta |dV| h - gamma dV |h|``, in
    volts-equivalent with ``d = 1``. Typical piezo values give a 10-15 % hysteresis loop width:
    alpha = 0.2, beta = 0.6, gamma = 0.1 (1/V) (the loop width is ~alpha/(beta+gamma) of the range
    for large sweeps).
    """

    alpha: float = 0.2
    beta_per_volt: float = 0.6
    gamma_per_volt: float = 0.1

    def update(self, h: NDArray[np.float64], dv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return h after a voltage increment dv (explicit Euler in the voltage increment)."""
        return (
            h
            + self.alpha * dv
            - self.beta_per_volt * np.abs(dv) * h
            - self.gamma_per_volt * dv * np.abs(h)
        )


@dataclass(frozen=True)
class NonIdealities:
    """Optional, seeded non-idealities of a real stage (all off by default).

    Attributes
    ----------
    saturate : bool
        Clamp the input to [voltage_min, voltage_max] before it reaches the plant.
    voltage_min, voltage_max : float
        Amplifier input range (V).
    input_delay_samples : int
        Whole samples of transport delay on the input.
    hysteresis : BoucWenHysteresis or None
        Piezo hysteresis, applied to ``V - voltage_bias``.
    noise_std : tuple of 3 floats
        Standard deviation of additive Gaussian output noise (m, m, rad).
    quantisation : tuple of 3 floats
        Output quantisation step (m, m, rad); 0 = none. Applied after noise.
    seed : int
        Seed of the noise generator.
    """

    saturate: bool = False
    voltage_min: float = 0.0
    voltage_max: float = 10.0
    input_delay_samples: int = 0
    hysteresis: BoucWenHysteresis | None = None
    noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quantisation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0

    def __post_init__(self) -> None:
        """Reject non-physical settings."""
        if self.input_delay_samples < 0:
            raise ModelError(f'input_delay_samples must be >= 0, got {self.input_delay_samples}')
        if not self.voltage_min < self.voltage_max:
            raise ModelError(
                f'voltage_min ({self.voltage_min}) must be < voltage_max ({self.voltage_max})'
            )
        if any(s < 0 for s in self.noise_std) or any(q < 0 for q in self.quantisation):
            raise ModelError('noise_std and quantisation must be >= 0')


@dataclass
class PlantSimulator:
    """Sample-by-sample ZOH simulation of the plant (one instance per run).

    Usage: read :meth:`output` (the measurement at sample k), then :meth:`advance` with the
    voltages held over [k dt, (k+1) dt).

    Parameters
    ----------
    dt_s : float
        Sample period (s).
    params : PlantParameters
        Plant parameters (default: nominal, eq. 9 consistent).
    voltage_bias : float
        Operating-point voltage of every leg (V); the model acts on ``V - voltage_bias``.
    pose_offset : array_like, shape (3,)
        Pose at the operating point (m, m, rad).
    nonideal : NonIdealities
        Optional non-idealities.
    """

    dt_s: float
    params: PlantParameters = field(default_factory=PlantParameters)
    voltage_bias: float = 5.0
    pose_offset: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    nonideal: NonIdealities = field(default_factory=NonIdealities)

    def __post_init__(self) -> None:
        """Discretise the plant and initialise the state at rest."""
        sys = state_space_model(self.params)
        self.ad, self.bd = zoh_discretise(np.asarray(sys.A), np.asarray(sys.B), self.dt_s)
        self.c = np.asarray(sys.C).copy()
        self.pose_offset = np.asarray(self.pose_offset, dtype=float).reshape(3)
        self.reset()

    def reset(self) -> None:
        """Back to rest at the operating point, time zero, noise generator re-seeded."""
        self.state = np.zeros(6)
        self.k = 0
        self._rng = np.random.default_rng(self.nonideal.seed)
        self._delay_line = [
            np.full(3, self.voltage_bias) for _ in range(self.nonideal.input_delay_samples)
        ]
        self._hyst_h = np.zeros(3)
        self._last_v = np.full(3, self.voltage_bias)

    @property
    def time_s(self) -> float:
        """Time of the current sample, k dt."""
        return self.k * self.dt_s

    def true_output(self) -> NDArray[np.float64]:
        """Noise-free pose at the current sample (m, m, rad)."""
        return self.c @ self.state + self.pose_offset

    def output(self) -> NDArray[np.float64]:
        """Measured pose at the current sample: true output plus noise, then quantised."""
        y = self.true_output()
        std = np.asarray(self.nonideal.noise_std)
        if np.any(std > 0):
            y = y + self._rng.normal(0.0, 1.0, 3) * std
        q = np.asarray(self.nonideal.quantisation)
        if np.any(q > 0):
            y = np.where(q > 0, np.round(y / np.where(q > 0, q, 1.0)) * q, y)
        return y

    def advance(self, volts: ArrayLike) -> None:
        """Hold ``volts`` (V1, V2, V3) over one sample and step the state to k + 1.

        Raises
        ------
        InvalidInputError
            If ``volts`` is not three finite numbers (the state is left unchanged).
        """
        v = np.asarray(volts, dtype=float).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InvalidInputError(f'volts must be 3 finite numbers, got {v.tolist()}')
        ni = self.nonideal
        if ni.saturate:
            v = np.clip(v, ni.voltage_min, ni.voltage_max)
        if self._delay_line:
            self._delay_line.append(v)
            v = self._delay_line.pop(0)
        du = v - self.voltage_bias
        if ni.hysteresis is not None:
            self._hyst_h = ni.hysteresis.update(self._hyst_h, v - self._last_v)
            du = du - self._hyst_h
        self._last_v = v
        self.state = self.ad @ self.state + self.bd @ du
        self.k += 1

    def run_open_loop(self, volts: ArrayLike) -> NDArray[np.float64]:
        """Simulate a whole input sequence (shape (N, 3)); returns the N measured outputs (N,
        3)."""
        u = np.asarray(volts, dtype=float)
        out = np.empty((u.shape[0], 3))
        for k in range(u.shape[0]):
            out[k] = self.output()
            self.advance(u[k])
        return out
