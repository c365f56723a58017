"""Figures of Sec. IV-V redrawn from our designs (matplotlib, Agg backend, PNG files).

* ``weights.png``: magnitudes of W_p, W_T and W_u (paper Fig. 8);
* ``controllers_bode.png``: Bode plots of the per-axis H2 and H-infinity controllers (Fig. 9);
* ``step_responses.png``: step responses of every law per axis (Fig. 11), in um and mdeg.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

from micro_platform_control.control.laws import merged_options
from micro_platform_control.control.mixsyn import synthesise
from micro_platform_control.control.weights import paper_weights
from micro_platform_control.errors import InvalidInputError

if TYPE_CHECKING:  # table2 imports the laws; plots is imported lazily by the CLI
    from micro_platform_control.control.table2 import LawRun

__all__ = ['plot_weights', 'plot_controller_bode', 'plot_step_responses', 'write_all']


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _out_dir(directory: str | Path) -> Path:
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(
            f'cannot create plot directory {str(path)!r}: {exc.strerror}'
        ) from exc
    return path


def plot_weights(directory: str | Path) -> Path:
    """Fig. 8: |W_p| (x/y and alpha), |W_T|, |W_u| in dB over 0.001 .. 10^4 Hz."""
    plt = _pyplot()
    w = paper_weights()
    f_hz = np.logspace(-3, 4, 600)
    omega = 2 * np.pi * f_hz
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogx(f_hz, 20 * np.log10(w.performance[0].magnitude(omega)), label='W_p (x, y)')
    ax.semilogx(f_hz, 20 * np.log10(w.performance[2].magnitude(omega)), '--', label='W_p (alpha)')
    ax.semilogx(f_hz, 20 * np.log10(w.complementary[0].magnitude(omega)), label='W_T')
    ax.semilogx(f_hz, np.full_like(f_hz, 20 * np.log10(w.control_effort[0])), label='W_u')
    ax.set_xlabel('frequency (Hz)')
    ax.set_ylabel('magnitude (dB)')
    ax.set_title('Weights of eq. (13) (paper Fig. 8)')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend()
    path = _out_dir(directory) / 'weights.png'
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_controller_bode(directory: str | Path, **options: object) -> Path:
    """Fig. 9: Bode plots of the per-axis K_i(s) of the H2 and H-infinity designs (x axis and alpha
    axis)."""
    plt = _pyplot()
    f_hz = np.logspace(-3, 4, 600)
    s = 2j * np.pi * f_hz
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    gamma_factor = merged_options(options)['hinf_gamma_factor']
    for name in ('h2', 'hinf'):
        axes = synthesise(name, structure='per-axis', gamma_factor=gamma_factor).axis_controllers
        for k, (ki, label) in enumerate(((axes[0], 'x, y'), (axes[2], 'alpha'))):
            a, b, c, d = (np.asarray(m) for m in (ki.A, ki.B, ki.C, ki.D))
            resp = np.array(
                [(c @ np.linalg.solve(si * np.eye(a.shape[0]) - a, b) + d)[0, 0] for si in s]
            )
            style = '-' if k == 0 else '--'
            ax_m.semilogx(f_hz, 20 * np.log10(np.abs(resp)), style, label=f'{name} {label}')
            ax_p.semilogx(
                f_hz, np.degrees(np.unwrap(np.angle(resp))), style, label=f'{name} {label}'
            )
    ax_m.set_ylabel('magnitude (dB)')
    ax_p.set_ylabel('phase (deg)')
    ax_p.set_xlabel('frequency (Hz)')
    ax_m.set_title('Per-axis H2 and H-infinity controllers K_i(s) (paper Fig. 9)')
    for ax in (ax_m, ax_p):
        ax.grid(True, which='both', alpha=0.3)
    ax_m.legend()
    path = _out_dir(directory) / 'controllers_bode.png'
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_step_responses(
    directory: str | Path, runs: Mapping[str, LawRun], *, title: str = ''
) -> Path:
    """Fig. 11: one column per axis, every law's response to that axis' step (um, um, mdeg)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    scale = (1e6, 1e6, np.degrees(1.0) * 1e3)
    units = ('x (um)', 'y (um)', 'alpha (mdeg)')
    for name, run in runs.items():
        res = run.result
        for axis, t_cmd, _initial, _target, t_end in _steps_in_reference(
            res.times_s, res.reference
        ):
            window = (res.times_s >= t_cmd) & (res.times_s < t_end)
            t_ms = (res.times_s[window] - t_cmd) * 1e3
            axes[axis].plot(t_ms, res.outputs[window, axis] * scale[axis], label=name)
    for axis in range(3):
        axes[axis].set_xlabel('time after the step (ms)')
        axes[axis].set_ylabel(units[axis])
        axes[axis].grid(True, alpha=0.3)
    axes[0].legend()
    fig.suptitle(title or 'Step responses (paper Fig. 11)')
    path = _out_dir(directory) / 'step_responses.png'
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _steps_in_reference(
    t: np.ndarray, ref: np.ndarray
) -> list[tuple[int, float, float, float, float]]:
    """(axis, t_cmd, initial, target, window_end) of every change of the sampled reference."""
    steps = []
    change = np.flatnonzero(np.any(np.diff(ref, axis=0) != 0, axis=1)) + 1
    ends = list(t[change[1:]]) + [t[-1] + (t[1] - t[0])]
    for k, t_end in zip(change, ends):
        for axis in range(3):
            if ref[k, axis] != ref[k - 1, axis]:
                steps.append((axis, t[k], ref[k - 1, axis], ref[k, axis], t_end))
    return steps


def write_all(
    directory: str | Path, runs: Mapping[str, LawRun], *, title: str = '', **options: object
) -> list[Path]:
    """All three figures into ``directory``; returns the paths."""
    return [
        plot_weights(directory),
        plot_controller_bode(directory, **options),
        plot_step_responses(directory, runs, title=title),
    ]
