"""
A localisation glitch on the paper circle: what it adds to max |e_d|, filtered pose against raw.

Issue 16's target: a 0.5 m glitch for 1 s adds at most 0.04 m to max |e_d|. The ROS-free loop
(:func:`lhd_smpc.scenario.run`, the same numbers as the ROS loop) runs the paper circle for
:data:`DURATION` s with the published position moved by :data:`SIZE` across the vehicle's
measured heading (to its left or right: the worst direction for ``e_d``) for a while, starting
at each of :data:`STARTS`, and compares max |e_d| (the true error, after :data:`SETTLE` s)
with the same run without the glitch. ``tracking_error`` reads the EKF's filtered pose
(``pose_source: filtered``, the node default), the fix unless the gate rejected it (``gated``,
the paper scenario's) or the raw one (``raw``); the odometry comes at 5 Hz (one measurement per
control period, the lockstep default) or 50 Hz. The last rows take the
EKF's ``gate_timeout`` down to 1 s, below the longer glitches: the filter re-initialises onto
the glitch and takes the track from before back when the fixes return to it.

A second table runs the whole paper scenario and the figure eight (400 s, no glitch) per pose
source and odometry rate: what the choice costs or gains on the ideal plant (the report's
rows are the paper scenario's ``gated``).
``python -m lhd_smpc.tools.benchmarks glitch`` prints the table (a few minutes on this machine).
"""

import math

from lhd_smpc.metrics import summarize
from lhd_smpc.nodes.bringup import config_path
from lhd_smpc.scenario import run, scenario_parameters
import numpy as np

SIZE = 0.5          # [m]
DURATION = 40.0     # simulated [s]
SETTLE = 10.0       # max |e_d| counted from here [s]
STARTS = (15.0, 20.1, 25.05)
LENGTHS = (0.6, 1.0, 2.5)
TARGET = 0.04       # [m] added to max |e_d| at most by a 1 s glitch
SOURCES = ('filtered', 'gated', 'raw')


def lateral_glitch(start, length, size=SIZE):
    """
    Return ``f(t, z) -> z``: the position moved by ``size`` to the left of the measured heading.

    For ``start <= t < start + length`` (to the nanosecond); otherwise ``z`` as it is.
    ``size < 0`` moves it to the right.
    """
    def transform(t, z):
        if not start - 1e-9 <= t < start + length - 1e-9:
            return z
        moved = np.array(z, dtype=float)
        moved[0] -= size * math.sin(moved[2])
        moved[1] += size * math.cos(moved[2])
        return moved
    return transform


def parameters(overrides=None, config='paper_circle.yaml'):
    """Return the scenario parameters of ``config`` with ``{node: {name: value}}`` over them."""
    path = config_path(config)
    base = scenario_parameters(str(path.parent), str(path))
    overrides = overrides or {}
    return {node: {**values, **overrides.get(node, {})} for node, values in base.items()}


def max_error(trace, settle=SETTLE):
    """Return max |e_d| of a trace from ``settle`` on [m]."""
    return float(np.max(np.abs(trace.e_d[trace.t >= settle])))


def added_max_error(values, starts=STARTS, length=1.0, size=SIZE, duration=DURATION):
    """
    Return ``(max |e_d| without a glitch, [added max |e_d| per glitch])`` [m].

    One glitch per start and side (``+size`` and ``-size``).
    """
    base = max_error(run(values, duration=duration).trace)
    added = []
    for start in starts:
        for side in (size, -size):
            trace = run(values, duration=duration,
                        measurement_transform=lateral_glitch(start, length, side)).trace
            added.append(max_error(trace) - base)
    return base, added


def main():
    """Print the added max |e_d| per pose source, odometry rate and glitch length."""
    print(f'Paper circle, {DURATION:.0f} s, a {SIZE} m glitch across the heading starting at '
          f'{", ".join(f"{start:g}" for start in STARTS)} s, left and right; max |e_d| from '
          f'{SETTLE:.0f} s. Target: a 1 s glitch adds at most {TARGET} m.\n')
    print('| pose_source | odometry | gate_timeout [s] | glitch [s] | max abs(e_d) without '
          '[m] | added, worst [m] | added, mean [m] |')
    print('|---|---|---|---|---|---|---|')
    cases = [(source, per_command, None, length) for source in SOURCES
             for per_command in (1, 10) for length in LENGTHS]
    cases += [('filtered', per_command, 1.0, length) for per_command in (1, 10)
              for length in (1.01, 1.5)]
    for source, per_command, timeout, length in cases:
        overrides = {'tracking_error': {'pose_source': source},
                     'kinematic_sim': {'measurements_per_command': per_command}}
        if timeout is not None:
            overrides['slip_estimator'] = {'gate_timeout': timeout}
        values = parameters(overrides)
        base, added = added_max_error(values, length=length)
        timeout = values['slip_estimator']['gate_timeout']
        print(f'| {source} | {5 * per_command} Hz | {timeout:g} | {length:g} | {base:.4f} | '
              f'{max(added):.4f} | {np.mean(added):.4f} |', flush=True)
    print('\nWithout a glitch, the whole scenario (400 s; the metrics of the report):\n')
    print('| scenario | pose_source | odometry | RMS e_d [m] | max abs(e_d) [m] |')
    print('|---|---|---|---|---|')
    for config in ('paper_circle.yaml', 'figure_eight.yaml'):
        for per_command in (1, 10):
            for source in SOURCES:
                values = parameters({'tracking_error': {'pose_source': source},
                                     'kinematic_sim': {'measurements_per_command': per_command}},
                                    config)
                metrics = summarize(run(values).trace)
                print(f'| {config} | {source} | {5 * per_command} Hz | '
                      f'{metrics["rms_e_d_m"]:.4f} | {metrics["max_e_d_m"]:.3f} |', flush=True)
