"""Self-tuning: identify the fine stage from a sine-dwell run, re-synthesise a law for it, predict
its Index.

Procedure (``micro-platform autotune``):

1. **Identify** (:func:`~micro_platform_control.analysis.sysid.sysid_run`, paper Sec. III.C): the
   shared second-order model ``G_ij(s) = K_ij wn^2 / (s^2 + 2 zeta wn s + wn^2)`` with linearised
   standard errors, converted to :class:`~micro_platform_control.plant.PlantParameters` by
   ``from_modal`` (eq. 8 with ``k = m wn^2``, ``c = 2 zeta wn m``, ``C = K k / kappa``; the laws
   see only ``C kappa / m`` and the denominator, so the assumed mass does not matter).
2. **Re-synthesise** the chosen law of :data:`~micro_platform_control.control.laws.LAW_REGISTRY`
   for the identified plant at the loop rate
   (:func:`~micro_platform_control.control.laws.design_laws` with ``params=identified``).
3. **Predict** the paper's Index (eq. 12) of the single-axis step experiment
   (:func:`~micro_platform_control.experiments.paper_steps`) on the identified plant, simulated
   with the law's design computation delay (``LAW_REGISTRY[law].design_delay_samples``), for the
   re-tuned law and for the law designed for the nominal plant; and the nominal law on the nominal
   plant, the reference the re-tuned law is meant to recover (within 1.2x).
4. **Write** the re-tuned law to a gains file
   (:func:`~micro_platform_control.control.gains_file.save_laws`) with the identified plant, its
   uncertainty and the source bag; ``fine_controller`` loads it with its ``gains_file`` parameter
   as ``<law>_tuned``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from micro_platform_control.analysis.run import load_run
from micro_platform_control.analysis.sysid import SysidResult, sysid_run
from micro_platform_control.control.gains_file import save_laws
from micro_platform_control.control.laws import DEFAULT_OPTIONS, LAW_REGISTRY, design_laws
from micro_platform_control.control.runtime import DiscreteLaw
from micro_platform_control.control.table2 import run_law
from micro_platform_control.errors import BagError, InvalidInputError
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters

__all__ = ['AutotuneResult', 'check_law_name', 'retune', 'autotune_bag', 'write_gains']


@dataclass
class AutotuneResult:
    """What :func:`retune` found (module docstring).

    Attributes
    ----------
    law_name : str
    loop_rate_hz : float
    sysid : SysidResult
        The identification (parameters, standard errors, measured points).
    identified : PlantParameters
    law : DiscreteLaw
        The re-tuned law (designed for ``identified``).
    delay_samples : int
        Computation delay the Index predictions are simulated with (the law's design delay).
    index_retuned : float
        Re-tuned law on the identified plant.
    index_nominal_design : float
        Law designed for the nominal plant, on the identified plant.
    index_nominal_reference : float
        Law designed for the nominal plant, on the nominal plant.
    stable_retuned, stable_nominal_design : bool
        Sampled loop (with the delay) on the identified plant has spectral radius < 1.
    """

    law_name: str
    loop_rate_hz: float
    sysid: SysidResult
    identified: PlantParameters
    law: DiscreteLaw
    delay_samples: int
    index_retuned: float
    index_nominal_design: float
    index_nominal_reference: float
    stable_retuned: bool
    stable_nominal_design: bool
    options: dict[str, object] = field(default_factory=dict)

    def plant_dict(self) -> dict[str, Any]:
        """The identified plant as stored in the gains file and printed by ``--json`` (SI)."""
        s = self.sysid
        return {
            'natural_frequency_rad_s': s.natural_frequency_rad_s,
            'natural_frequency_std': s.natural_frequency_std,
            'damping_ratio': s.damping_ratio,
            'damping_ratio_std': s.damping_ratio_std,
            'dc_gain': np.asarray(s.dc_gain).tolist(),
            'dc_gain_std': np.asarray(s.dc_gain_std).tolist(),
            'denominator': [
                1.0,
                2 * s.damping_ratio * s.natural_frequency_rad_s,
                s.natural_frequency_rad_s**2,
            ],
            'identification_delay_samples': s.delay_samples,
            'identification_dt_s': s.dt_s,
            'rms_relative_residual': s.rms_relative_residual,
            'pairing': s.pairing,
            'source_bag': s.bag,
        }

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (non-finite Index values as null)."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        nominal = PlantParameters()
        return {
            'bag': self.sysid.bag,
            'controller': self.law_name,
            'loop_rate_hz': self.loop_rate_hz,
            'identified': self.plant_dict(),
            'nominal': {
                'natural_frequency_rad_s': nominal.natural_frequency_rad_s,
                'damping_ratio': nominal.damping_ratio,
                'dc_gain': nominal.dc_gain.tolist(),
            },
            'delay_samples': self.delay_samples,
            'predicted_index': {
                'retuned_on_identified': num(self.index_retuned),
                'nominal_design_on_identified': num(self.index_nominal_design),
                'nominal_design_on_nominal': num(self.index_nominal_reference),
            },
            'stable': {
                'retuned_on_identified': self.stable_retuned,
                'nominal_design_on_identified': self.stable_nominal_design,
            },
            'warnings': list(self.sysid.warnings),
        }


def check_law_name(name: str) -> str:
    """``name`` if it is a registered law, else InvalidInputError listing them."""
    if name not in LAW_REGISTRY:
        raise InvalidInputError(
            f'unknown control law {name!r}; choose one of {", ".join(sorted(LAW_REGISTRY))}'
        )
    return name


def retune(
    sysid: SysidResult, *, law: str, loop_rate_hz: float | None = None, **options: object
) -> AutotuneResult:
    """Steps 2-3 of the module docstring for an identification result.

    Parameters
    ----------
    sysid : SysidResult
    law : str, keyword-only
        A name of :data:`LAW_REGISTRY`.
    loop_rate_hz : float, optional, keyword-only
        Loop rate of the law (Hz); default the sample rate of the identification run.
    **options
        ``design_laws`` options (same for the re-tuned and the nominal design).

    Raises
    ------
    InvalidInputError
        Unknown law, or a loop rate that is not finite and > 0.
    SynthesisError
        The synthesis failed for the identified plant.
    """
    check_law_name(law)
    rate = float(loop_rate_hz) if loop_rate_hz is not None else float(round(1.0 / sysid.dt_s, 6))
    if not (math.isfinite(rate) and 0 < rate <= 1e6):
        raise InvalidInputError(
            f'loop rate must be finite and in (0, 1e6] Hz, got {loop_rate_hz!r}'
        )
    identified = sysid.plant_parameters()
    nominal = PlantParameters()
    tuned = design_laws(loop_rate_hz=rate, params=identified, names=(law,), **options)
    nominal_laws = design_laws(loop_rate_hz=rate, params=nominal, names=(law,), **options)
    merged = dict(DEFAULT_OPTIONS)
    merged.update(options)
    delay = LAW_REGISTRY[law].design_delay_samples(merged)
    schedule = paper_steps()
    run_tuned = run_law(
        law, tuned, schedule=schedule, params=identified, extra_delay_samples=delay
    )
    run_nominal = run_law(
        law,
        nominal_laws,
        schedule=schedule,
        params=nominal,
        sim_params=identified,
        extra_delay_samples=delay,
    )
    run_reference = run_law(
        law, nominal_laws, schedule=schedule, params=nominal, extra_delay_samples=delay
    )
    return AutotuneResult(
        law_name=law,
        loop_rate_hz=rate,
        sysid=sysid,
        identified=identified,
        law=tuned[law],
        delay_samples=delay,
        index_retuned=run_tuned.index,
        index_nominal_design=run_nominal.index,
        index_nominal_reference=run_reference.index,
        stable_retuned=run_tuned.stable,
        stable_nominal_design=run_nominal.stable,
        options=dict(options),
    )


def autotune_bag(
    bag: str | Path,
    *,
    law: str,
    loop_rate_hz: float | None = None,
    namespace: str | None = None,
    discard_s: float = 0.04,
    **options: object,
) -> AutotuneResult:
    """Identify from a sine-dwell bag and re-tune ``law`` (steps 1-3).

    Raises
    ------
    BagError
        Unreadable bag, missing topics, or no sine dwell in it (from :func:`sysid_run`).
    InvalidInputError, SynthesisError
        As :func:`retune`.
    """
    check_law_name(law)
    run = load_run(bag, namespace=namespace, need_volts=True)
    sysid = sysid_run(run, discard_s=discard_s)
    sysid.warnings = list(run.warnings) + list(sysid.warnings)
    try:
        return retune(sysid, law=law, loop_rate_hz=loop_rate_hz, **options)
    except np.linalg.LinAlgError:
        raise BagError(
            f'{sysid.bag}: the identified gain matrix is singular (a voltage with no measurable '
            'effect '
            'on the pose); check the dwell and the sensors, the plant cannot be re-tuned from it'
        ) from None


def write_gains(
    path: str | Path, result: AutotuneResult, *, created_by: str = 'micro-platform autotune'
) -> Path:
    """Step 4: the re-tuned law (under its registry name) and the identified plant to a gains file.

    Raises
    ------
    InvalidInputError
        The file cannot be written (the message names it and the reason).
    """
    plant: Mapping[str, Any] = {
        **result.plant_dict(),
        'loop_rate_hz': result.loop_rate_hz,
        'predicted_index': result.as_dict()['predicted_index'],
        'design_options': {k: v for k, v in result.options.items()},
    }
    try:
        return save_laws(path, {result.law_name: result.law}, plant=plant, created_by=created_by)
    except OSError as exc:
        raise InvalidInputError(f'cannot write gains file {path}: {exc.strerror or exc}') from None
