"""Step experiments: schedules of absolute pose commands (SI), shared by the offline simulation and
the nodes.

A :class:`StepSchedule` is a list of (time, pose) commands. The rule that makes offline and on-line
runs agree sample for sample: **a command with time t_s is in force for every sample k with k dt_s
>= t_s** (the controller keeps a queue ordered by time; a command stamped in the past applies at
the next sample).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml
from numpy.typing import NDArray

from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.errors import InvalidInputError

__all__ = [
    'PoseCommand',
    'StepSchedule',
    'paper_steps',
    'PAPER_STEP_SIZES',
    'AXES',
    'EXPERIMENTS',
    'load_schedule',
    'schedule_for',
    'sine_dwell_plan',
]

#: Axis names in pose order.
AXES: tuple[str, str, str] = ('x', 'y', 'alpha')

#: The paper's steps (Sec. V.A): 0.001 mm in x and y, 0.002 degree in alpha, in SI (m, m, rad).
PAPER_STEP_SIZES: NDArray[np.float64] = np.array([1e-6, 1e-6, np.deg2rad(0.002)])


@dataclass(frozen=True)
class PoseCommand:
    """One absolute pose command: in force from ``t_s`` on (s), pose (x m, y m, alpha rad)."""

    t_s: float
    pose: tuple[float, float, float]

    def __post_init__(self) -> None:
        """Reject non-finite times or poses, naming the field."""
        if not np.isfinite(self.t_s) or self.t_s < 0:
            raise InvalidInputError(f'command time t_s must be finite and >= 0, got {self.t_s!r}')
        for name, value in zip(AXES, self.pose):
            if not np.isfinite(value):
                raise InvalidInputError(f'pose command field {name} is not finite: {value!r}')


@dataclass(frozen=True)
class StepSchedule:
    """An ordered list of pose commands plus the run's end time (s)."""

    commands: tuple[PoseCommand, ...]
    duration_s: float
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = 'custom'

    def __post_init__(self) -> None:
        """Sort check and duration check."""
        times = [c.t_s for c in self.commands]
        if times != sorted(times):
            raise InvalidInputError('schedule commands must be in increasing time order')
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise InvalidInputError(f'duration_s must be > 0, got {self.duration_s!r}')

    def reference_at_samples(
        self, dt_s: float, n_samples: int | None = None
    ) -> NDArray[np.float64]:
        """Reference pose for samples k = 0..N-1 under the rule "in force when k dt >= t_s" (N,
        3)."""
        n = int(round(self.duration_s / dt_s)) if n_samples is None else n_samples
        ref = np.tile(np.asarray(self.initial_pose, dtype=float), (n, 1))
        t = np.arange(n) * dt_s
        for cmd in self.commands:
            # tolerance of 1e-9 dt so that a command at exactly k dt applies at k despite round-off
            ref[t >= cmd.t_s - 1e-9 * dt_s] = cmd.pose
        return ref

    @classmethod
    def from_rows(
        cls,
        rows: Iterable[Sequence[float]],
        *,
        duration_s: float,
        name: str = 'custom',
        initial_pose: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> StepSchedule:
        """Build from rows ``(t_s, x, y, alpha)``."""
        cmds = tuple(
            PoseCommand(float(r[0]), (float(r[1]), float(r[2]), float(r[3]))) for r in rows
        )
        init = (float(initial_pose[0]), float(initial_pose[1]), float(initial_pose[2]))
        return cls(commands=cmds, duration_s=duration_s, name=name, initial_pose=init)


def paper_steps(
    *,
    simultaneous: bool = False,
    hold_s: float = 0.15,
    lead_s: float = 0.01,
    step_sizes: Sequence[float] | None = None,
) -> StepSchedule:
    """The paper's step experiment (Fig. 11, Table II).

    Single-axis (default): x steps at ``lead_s``, then y at ``lead_s + hold_s``, then alpha, each
    held for ``hold_s`` while the others stay; Table II reports one response per axis and the paper
    shows them as separate plots, and a single-axis step isolates each loop's response from the
    others'. Simultaneous: all three axes step together at ``lead_s`` (harder on the voltage
    range).
    """
    sizes = PAPER_STEP_SIZES if step_sizes is None else np.asarray(step_sizes, dtype=float)
    if simultaneous:
        rows = [(lead_s, *sizes)]
        return StepSchedule.from_rows(rows, duration_s=lead_s + hold_s, name='paper-simultaneous')
    pose = np.zeros(3)
    rows = []
    for axis in range(3):
        pose = pose.copy()
        pose[axis] = sizes[axis]
        rows.append((lead_s + axis * hold_s, *pose))
    return StepSchedule.from_rows(rows, duration_s=lead_s + 3 * hold_s, name='paper-single-axis')


#: Built-in experiments (parameter ``experiment``); sine_dwell drives the voltages itself (no
#: controller).
EXPERIMENTS = ('steps', 'simultaneous', 'sine_dwell', 'moves')


def load_schedule(path: str | Path) -> StepSchedule:
    """Read a step schedule from YAML.

    Format (SI: s, m, rad)::

        name: my-steps            # optional
        duration_s: 0.5
        initial_pose: [0, 0, 0]   # optional
        commands:
          - {t_s: 0.01, pose: [1.0e-6, 0.0, 0.0]}
          - {t_s: 0.2,  pose: [1.0e-6, 1.0e-6, 0.0]}

    Raises
    ------
    InvalidInputError
        Unreadable file, malformed YAML or a field missing or of the wrong kind (the message names
        it).
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except OSError as exc:
        raise InvalidInputError(f'cannot read experiment file {p}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f'experiment file {p} is not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise InvalidInputError(
            f'experiment file {p}: expected a mapping with duration_s and commands'
        )
    try:
        rows = [(float(c['t_s']), *[float(v) for v in c['pose']]) for c in data['commands']]
        duration = float(data['duration_s'])
        initial = [float(v) for v in data.get('initial_pose', (0.0, 0.0, 0.0))]
    except KeyError as exc:
        raise InvalidInputError(f'experiment file {p}: missing field {exc.args[0]!r}') from None
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f'experiment file {p}: malformed command or number ({exc})'
        ) from None
    if any(len(r) != 4 for r in rows) or len(initial) != 3:
        raise InvalidInputError(
            f'experiment file {p}: every pose needs 3 values (x m, y m, alpha rad)'
        )
    return StepSchedule.from_rows(
        rows, duration_s=duration, name=str(data.get('name', p.stem)), initial_pose=initial
    )


def sine_dwell_plan(fields: Mapping[str, Any] | None = None) -> SineDwellPlan:
    """The identification plan of ``experiment: sine_dwell``: analysis.sine_dwell defaults,
    overridden by ``fields`` (SineDwellPlan fields, e.g. ``{"frequencies_hz": [10.0, 30.0],
    "dwell_cycles": 3}``; the experiment node passes its parameters ``sine_dwell.<field>``).

    Raises
    ------
    InvalidInputError
        An unknown field (named), or a field SineDwellPlan rejects.
    """
    import dataclasses

    options = dict(fields or {})
    known = {f.name for f in dataclasses.fields(SineDwellPlan)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InvalidInputError(
            f'sine dwell plan: unknown field(s) {unknown}; known: {sorted(known)}'
        )
    for key in ('frequencies_hz', 'channels'):
        if key in options:
            options[key] = tuple(options[key])
    return SineDwellPlan(**options)


def schedule_for(experiment: str, experiment_file: str = '') -> StepSchedule:
    """The schedule a given ``experiment`` / ``experiment_file`` parameter pair selects."""
    if experiment_file:
        return load_schedule(experiment_file)
    if experiment == 'steps':
        return paper_steps()
    if experiment == 'simultaneous':
        return paper_steps(simultaneous=True)
    if (
        experiment == 'moves'
    ):  # dual-stage moves, sent by the coordinator itself; the run lasts the schedule
        from micro_platform_control.dual_stage_sim import move_schedule

        return StepSchedule(
            commands=(), duration_s=float(move_schedule().duration_s), name='moves'
        )
    if experiment == 'sine_dwell':  # no pose commands; the run lasts as long as the plan
        return StepSchedule(
            commands=(), duration_s=float(sine_dwell_plan().duration_s), name='sine-dwell'
        )
    raise InvalidInputError(
        f'unknown experiment {experiment!r}; use one of {list(EXPERIMENTS)} or experiment_file'
    )
