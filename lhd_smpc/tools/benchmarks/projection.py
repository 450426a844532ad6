"""
Projection benchmark: 10 000 projections onto a 2 000-pose path, wall time.

The path is a figure eight (it crosses itself) rebuilt from 2 000 sampled poses, as the
tracking_error node rebuilds it from ``reference_path``. The poses drive along it 0.4 m per step
(2 m/s at T_s = 0.2 s) with a lateral offset of up to 0.5 m, several laps. Four ways: the
windowed search the Tracker uses, the full search (no hint) by distance alone and given the
pose's heading (the branch nearest the heading where branches are about as near), and the full
error computation ``Tracker.update``. The progress error is checked against the truth.
"""

import math
import time

from lhd_smpc.path import ReferencePath
from lhd_smpc.tracking import Tracker
import numpy as np

POSES = 10_000
KNOTS = 2_000
STEP = 0.4


def _workload():
    shape = ReferencePath.figure_eight((0.0, 0.0), half_length=30.0, half_width=15.0)
    xy, yaw = shape.sample(shape.length / (KNOTS - 1))
    path = ReferencePath.from_poses(xy, yaw)
    s_true = np.mod(STEP * np.arange(POSES), path.length)
    lateral = 0.5 * np.sin(0.05 * np.arange(POSES))
    heading = np.array([path.heading(s) for s in s_true])
    normal = np.stack((-np.sin(heading), np.cos(heading)), axis=1)
    points = path.position(s_true) + lateral[:, None] * normal
    return path, s_true, [tuple(point) for point in points.tolist()], heading.tolist()


def _s_error(path, s, s_true):
    gap = np.mod(np.asarray(s) - s_true + 0.5 * path.length, path.length) - 0.5 * path.length
    return float(np.max(np.abs(gap)))


def main():
    """Print the Markdown table of the projection benchmark."""
    path, s_true, points, heading = _workload()
    rows = []

    start = time.perf_counter()
    hint, found = None, []
    for point in points:
        hint = path.project(point, s_hint=hint).s
        found.append(hint)
    rows.append(('windowed (s_hint = previous progress)', time.perf_counter() - start,
                 _s_error(path, found, s_true)))

    start = time.perf_counter()
    found = [path.project(point).s for point in points]
    rows.append(('full search (no hint), by distance', time.perf_counter() - start,
                 _s_error(path, found, s_true)))

    start = time.perf_counter()
    found = [path.project(point, heading=theta).s for point, theta in zip(points, heading)]
    rows.append(('full search (no hint), given the heading', time.perf_counter() - start,
                 _s_error(path, found, s_true)))

    tracker = Tracker(path)
    start = time.perf_counter()
    found = [tracker.update(x, y, theta, 0.1, 0.01, 0.02).s
             for (x, y), theta in zip(points, heading)]
    rows.append(('Tracker.update (windowed + e_d, e_h, e_c)', time.perf_counter() - start,
                 _s_error(path, found, s_true)))

    print(f'{POSES} projections onto a {len(path.knots[0])}-knot figure eight '
          f'({path.length:.1f} m, closed, self-crossing), {STEP} m per step\n')
    print('| method | total [s] | per call [us] | max progress error [m] |')
    print('|---|---|---|---|')
    for name, seconds, error in rows:
        print(f'| {name} | {seconds:.3f} | {seconds / POSES * 1e6:.1f} | {error:.2e} |')
    if not math.isfinite(rows[0][2]) or rows[0][2] > 1e-3:
        print('\nWARNING: the windowed progress deviates from the truth')


if __name__ == '__main__':
    main()
