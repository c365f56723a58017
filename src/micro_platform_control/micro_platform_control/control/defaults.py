"""Default design constants of the laws, in a module without imports (the parameter tables read
them, and must not pull in the synthesis libraries). :mod:`.pid`, :mod:`.mixsyn` and
:mod:`.runtime` re-export them."""

from __future__ import annotations

__all__ = [
    'DEFAULT_TAU_C_S',
    'DEFAULT_DERIVATIVE_FILTER_N',
    'ROBUST_PIDF',
    'ROBUST_LOOP_RATE_HZ',
    'ROBUST_RISE_TIME_S',
    'DEFAULT_GAMMA_FACTOR',
    'DEFAULT_TRACKING_TIME_S',
    'REALTIME_FF_SLEW_V_PER_S',
]

#: SIMC closed-loop time constant that reproduces the paper's gains (s).
DEFAULT_TAU_C_S = 0.6e-3
#: Derivative filter ratio N = tau_D / tau_F (the classic textbook value; the paper states none).
DEFAULT_DERIVATIVE_FILTER_N = 10.0

#: Feedback of the ``robust`` law: parallel PIDF gains (kp [V/unit], ki [V/(unit s)], kd [V
#: s/unit], tf [s]) per decoupled axis, from a worst-case search over the 18-plant grid at 10 kHz
#: with one sample of computation delay, constrained to stability on the 128 per-leg corners with
#: one and two samples of delay (``bench/tune_robust.py`` reproduces it; docs/beyond_the_paper.md).
ROBUST_PIDF: tuple[float, float, float, float] = (
    26.84691628678764,
    1243.329743804532,
    0.04605920669469877,
    0.000156609549104247,
)
#: Loop rate the robust law is tuned for (Hz); at other rates it is not offered (at 1 kHz these
#: gains are unstable).
ROBUST_LOOP_RATE_HZ = 10000.0
#: Duration of the robust law's minimum-jerk feedforward (s), from the same search.
ROBUST_RISE_TIME_S = 0.013510403260942126

#: H-infinity level used, relative to the optimum. At gamma_opt the central controller is singular:
#: one pole runs off to -1.5e6 rad/s (per axis; -1e10 for MIMO) and no sampled implementation below
#: ~100 kHz is stable. 5 % above the optimum (MATLAB's hinfsyn also stops at a relative tolerance)
#: moves it to -1.3e3 rad/s.
DEFAULT_GAMMA_FACTOR = 1.05

#: Anti-windup tracking time T_t (s): sqrt(tau_I tau_D) of the paper's PID (Astrom's rule), 4.48
#: ms.
DEFAULT_TRACKING_TIME_S = 4.48e-3

#: The ``ff_slew_v_per_s`` of real time (V/s per leg): 90 % of the hardware bridge's default slew
#: limit (``slew_rate_v_per_s`` = 1000 V/s), which measures its step on the wall clock, so that a
#: sample that comes up to 0.1 ms early still passes the sequence unclipped. Unlimited, the
#: minimum-time input at 1 kHz changes a leg by 1.5 V in one sample; the bridge cut that to 1 V,
#: the braking pulse was lost and the 1 um step overshot by 125 % (docs/benchmarks.md).
REALTIME_FF_SLEW_V_PER_S = 900.0
