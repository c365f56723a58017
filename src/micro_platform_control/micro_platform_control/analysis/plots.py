"""PNG plots of the analysis (matplotlib, Agg backend; no display needed).

* :func:`plot_step_responses`: paper Fig. 11 style, one column per axis (x, y, alpha), the first
  step of each axis of every bag overlaid, time from the command; the settling band (dotted), the
  measured settling time (vertical line) and the overshoot peak (marker) of each bag; the voltages
  V1..V3 under the responses. Units at this edge: um for x and y, millidegrees for alpha, V, ms.
* :func:`plot_replay`: recorded vs model pose per axis (``replay``).
* :func:`plot_bode`: measured frequency-response points over the fitted model (``sysid``, Fig. 5
  style).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from micro_platform_control.experiments import AXES

if TYPE_CHECKING:  # pragma: no cover
    from micro_platform_control.analysis.replay import ReplayResult
    from micro_platform_control.analysis.report import BagAnalysis
    from micro_platform_control.analysis.sysid import SysidResult

__all__ = ['plot_step_responses', 'plot_replay', 'plot_bode', 'AXIS_SCALE', 'AXIS_UNIT']

#: Display scale of each axis (SI -> um, um, millidegree) and its unit label.
AXIS_SCALE = (1e6, 1e6, np.rad2deg(1.0) * 1e3)
AXIS_UNIT = ('um', 'um', 'mdeg')


def _pyplot():  # noqa: ANN202 - the matplotlib.pyplot module
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def plot_step_responses(
    analyses: list[BagAnalysis], *, out_dir: str | Path, band: float
) -> list[Path]:
    """Write ``step_responses.png`` (first step per axis, all bags overlaid) into ``out_dir``."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(
        2, 3, figsize=(13, 6.5), sharex='col', gridspec_kw={'height_ratios': [2, 1]}, squeeze=False
    )
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for b, a in enumerate(analyses):
        colour = colours[b % len(colours)]
        label = a.run.controller or a.run.bag
        firsts = {}
        for r in a.results:
            if r.metrics is not None and r.step.axis not in firsts:
                firsts[r.step.axis] = r
        for axis in range(3):
            ax, axv = axes[0, axis], axes[1, axis]
            if axis not in firsts:
                continue
            r = firsts[axis]
            s, m = r.step, r.metrics
            assert m is not None  # only steps with metrics are kept above
            t = a.run.pose_t_s
            inside = (t >= s.t_cmd_s - 0.1 * (s.t_end_s - s.t_cmd_s)) & (t <= s.t_end_s)
            scale = AXIS_SCALE[axis]
            tt = (t[inside] - s.t_cmd_s) * 1e3
            ax.plot(tt, a.run.pose[inside, axis] * scale, color=colour, lw=1.2, label=label)
            ax.step(
                [tt[0], 0.0, tt[-1]],
                np.array([s.initial, s.target, s.target]) * scale,
                where='post',
                color=colour,
                lw=0.8,
                ls='--',
                alpha=0.6,
            )
            half = band * abs(s.target - s.initial) * scale
            for edge in (s.target * scale - half, s.target * scale + half):
                ax.axhline(edge, color=colour, lw=0.7, ls=':', alpha=0.8)
            if m.settling_time_s is not None:
                ax.axvline(m.settling_time_s * 1e3, color=colour, lw=0.8, ls='-.', alpha=0.8)
                ax.annotate(
                    f'Ts {m.settling_time_s * 1e3:.1f} ms',
                    (m.settling_time_s * 1e3, s.target * scale),
                    textcoords='offset points',
                    xytext=(4, -12 - 10 * b),
                    fontsize=7,
                    color=colour,
                )
            window = (t >= s.t_cmd_s) & (t <= s.t_end_s)
            if m.overshoot_pct > 0 and np.any(window):
                y = a.run.pose[window, axis]
                k = int(np.argmax((y - s.target) * np.sign(s.target - s.initial)))
                ax.plot((t[window][k] - s.t_cmd_s) * 1e3, y[k] * scale, 'v', color=colour, ms=6)
                ax.annotate(
                    f'OS {m.overshoot_pct:.2f} %',
                    ((t[window][k] - s.t_cmd_s) * 1e3, y[k] * scale),
                    textcoords='offset points',
                    xytext=(4, 4 + 10 * b),
                    fontsize=7,
                    color=colour,
                )
            vt = a.run.volts_t_s
            vin = (vt >= s.t_cmd_s - 0.1 * (s.t_end_s - s.t_cmd_s)) & (vt <= s.t_end_s)
            if np.any(vin):
                for ch, ls in zip(range(3), ('-', '--', ':')):
                    axv.step(
                        (vt[vin] - s.t_cmd_s) * 1e3,
                        a.run.volts[vin, ch],
                        where='post',
                        color=colour,
                        ls=ls,
                        lw=0.9,
                        label=f'{label} V{ch + 1}' if axis == 0 else None,
                    )
    for axis in range(3):
        axes[0, axis].set_title(f'{AXES[axis]} step response')
        axes[0, axis].set_ylabel(f'{AXES[axis]} ({AXIS_UNIT[axis]})')
        axes[0, axis].grid(True, alpha=0.3)
        axes[1, axis].set_xlabel('time from the command (ms)')
        axes[1, axis].set_ylabel('voltage (V)')
        axes[1, axis].grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    if axes[1, 0].get_legend_handles_labels()[0]:
        axes[1, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(f'step responses (band {band:g} x |step| dotted, settling dash-dot, overshoot v)')
    fig.tight_layout()
    path = out / 'step_responses.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def plot_replay(result: ReplayResult, *, out_path: str | Path) -> Path:
    """Recorded and model pose per axis, with the fit in each title."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for axis in range(3):
        ax = axes[axis]
        ax.plot(result.t_s, result.recorded[:, axis] * AXIS_SCALE[axis], lw=1.0, label='recorded')
        ax.plot(
            result.t_s, result.model[:, axis] * AXIS_SCALE[axis], lw=1.0, ls='--', label='model'
        )
        ax.set_ylabel(f'{AXES[axis]} ({AXIS_UNIT[axis]})')
        ax.set_title(f'{AXES[axis]}: fit {result.fit_pct[axis]:.2f} % (NRMSE)', fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    for ch in range(3):
        axes[3].step(result.t_s, result.volts[:, ch], where='post', lw=0.8, label=f'V{ch + 1}')
    axes[3].set_ylabel('voltage (V)')
    axes[3].set_xlabel('time (s)')
    axes[3].legend(fontsize=8)
    fig.tight_layout()
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_bode(result: SysidResult, *, out_path: str | Path) -> Path:
    """Fig. 5 style: magnitude (dB of SI units per V) and phase of the 9 pairs; points measured,
    lines fitted."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    f_min = float(np.min(result.frequencies_hz)) / 1.5
    f_max = float(np.max(result.frequencies_hz)) * 1.5
    f_line = np.logspace(np.log10(f_min), np.log10(f_max), 300)
    model = result.model_response(f_line)
    markers = ('D', 's', 'o')
    for out in range(3):
        for inp in range(3):
            pts = result.measured[:, out, inp]
            ok = np.isfinite(pts)
            (line,) = axes[0, out].semilogx(
                f_line,
                20 * np.log10(np.abs(model[:, out, inp]) + 1e-300),
                lw=1.0,
                label=f'V{inp + 1} model',
            )
            c = line.get_color()
            axes[0, out].semilogx(
                result.frequencies_hz[ok],
                20 * np.log10(np.abs(pts[ok])),
                markers[inp],
                color=c,
                ms=5,
                mfc='none',
                label=f'V{inp + 1} measured',
            )
            axes[1, out].semilogx(
                f_line, np.rad2deg(np.unwrap(np.angle(model[:, out, inp]))), lw=1.0, color=c
            )
            # measured phase shifted by whole turns to lie next to the (unwrapped) model curve
            ref = np.interp(
                result.frequencies_hz[ok],
                f_line,
                np.rad2deg(np.unwrap(np.angle(model[:, out, inp]))),
            )
            phase = np.rad2deg(np.angle(pts[ok]))
            phase = phase + 360.0 * np.round((ref - phase) / 360.0)
            axes[1, out].semilogx(
                result.frequencies_hz[ok], phase, markers[inp], color=c, ms=5, mfc='none'
            )
        axes[0, out].set_title(f'output {AXES[out]}')
        axes[0, out].set_ylabel('magnitude (dB, SI/V)')
        axes[1, out].set_ylabel('phase (deg)')
        axes[1, out].set_xlabel('frequency (Hz)')
        for ax in axes[:, out]:
            ax.grid(True, which='both', alpha=0.3)
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(
        f'identified: wn = {result.natural_frequency_rad_s:.1f} rad/s, '
        f'zeta = {result.damping_ratio:.4f}, delay {result.delay_samples} sample(s)'
    )
    fig.tight_layout()
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
