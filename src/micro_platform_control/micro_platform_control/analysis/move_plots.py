"""PNG plot of dual-stage moves: coarse, fine and total motion on one time axis.

Left column: the total pose (measured) and the coarse-realised pose ``FK(0, Y_c)`` (the pose with
the fine stage at mid-stroke), in mm and degrees. Right column: the fine stage's share, total -
coarse, in um and urad, and the error to the target in nm and urad (symmetric log scale, linear
inside the band, dotted). All panels share the time axis; move commands are dashed lines.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND

__all__ = ['plot_moves', 'coarse_pose_series']


def coarse_pose_series(coarse_m: ArrayLike) -> np.ndarray:
    """FK(0, Y_c) for each row of coarse positions (n, 3) (m, m, rad)."""
    from micro_platform_control import kinematics as kin

    geo = kin.Geometry()
    rows = np.asarray(coarse_m, dtype=float).reshape(-1, 3)
    return np.array([kin.forward_closed_form(np.zeros(3), c, geo) for c in rows])


def plot_moves(
    path: str | Path,
    *,
    t_s: ArrayLike,
    pose: ArrayLike,
    coarse_t_s: ArrayLike,
    coarse_pose: ArrayLike,
    move_t_s: ArrayLike,
    targets: ArrayLike,
    title: str = '',
    band: ArrayLike = DEFAULT_MOVE_BAND,
) -> Path:
    """Write the figure (module docstring) to ``path``; returns it. The error axis is linear inside
    ``band``."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    band = np.asarray(band, dtype=float).reshape(3)
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(pose, dtype=float).reshape(-1, 3)
    tc = np.asarray(coarse_t_s, dtype=float)
    yc = np.asarray(coarse_pose, dtype=float).reshape(-1, 3)
    tm = np.asarray(move_t_s, dtype=float)
    tg = np.asarray(targets, dtype=float).reshape(-1, 3)
    coarse_at_pose = (
        np.column_stack([np.interp(t, tc, yc[:, i]) for i in range(3)])
        if tc.size
        else np.zeros_like(y)
    )
    idx = np.clip(np.searchsorted(tm, t, side='right') - 1, 0, None)
    target_at = tg[idx] if tg.size else np.full_like(y, np.nan)
    big = [(1e3, 'mm'), (1e3, 'mm'), (180.0 / np.pi, 'deg')]
    small = [(1e6, 'um'), (1e6, 'um'), (1e6, 'urad')]
    err_scale = [(1e9, 'nm'), (1e9, 'nm'), (1e6, 'urad')]
    fig, axes = plt.subplots(3, 2, figsize=(13, 8), sharex=True)
    for i, name in enumerate(('x', 'y', 'alpha')):
        ax, axf = axes[i, 0], axes[i, 1]
        ax.plot(t, y[:, i] * big[i][0], lw=1.2, label='total (scales)')
        if tc.size:
            ax.plot(tc, yc[:, i] * big[i][0], lw=0.9, ls='--', label='coarse: FK(0, Y_c)')
        ax.set_ylabel(f'{name} ({big[i][1]})')
        axf.plot(
            t,
            (y[:, i] - coarse_at_pose[:, i]) * small[i][0],
            lw=1.0,
            label=f'fine: total - coarse ({small[i][1]})',
        )
        axe = axf.twinx()
        axe.plot(
            t, (target_at[:, i] - y[:, i]) * err_scale[i][0], lw=0.7, color='tab:red', alpha=0.7
        )
        axe.set_yscale(
            'symlog', linthresh=band[i] * err_scale[i][0]
        )  # linear inside the band, log outside
        axe.axhline(band[i] * err_scale[i][0], color='tab:red', lw=0.5, ls=':')
        axe.axhline(-band[i] * err_scale[i][0], color='tab:red', lw=0.5, ls=':')
        axe.set_ylabel(f'error to target ({err_scale[i][1]})', color='tab:red')
        axf.set_ylabel(f'fine {name} ({small[i][1]})')
        for ti in tm:
            ax.axvline(ti, color='grey', lw=0.6, ls=':')
            axf.axvline(ti, color='grey', lw=0.6, ls=':')
        if i == 0:
            ax.legend(loc='best', fontsize=8)
            axf.legend(loc='upper left', fontsize=8)
    axes[-1, 0].set_xlabel('time (s)')
    axes[-1, 1].set_xlabel('time (s)')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
