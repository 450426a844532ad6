"""
Routes as a vehicle drives them: closed or open, and where an open one ends.

A received ``nav_msgs/Path`` says nothing about being a loop. Many planners publish a closed
loop without repeating the first pose; treated as open, the vehicle would follow the straight
extension past the seam and then jump back to the start. :func:`closed_of` decides:

- ``closed: 'true'`` or ``'false'`` forces either;
- ``closed: 'auto'`` (the default) takes the path as closed when its last pose repeats its first
  or lies within ``tolerance`` of it, and the seam continues the direction of travel: the
  travel directions of the last and of the first interval (and of the gap between the last and
  the first pose, when there is one) agree within :data:`SEAM_ANGLE`. An out-and-back route
  (forward to a point and back to the start) ends where it starts but against its start
  direction, so it stays open.

An open path ends: :func:`lhd_smpc.direction.passed_segment_end` says when the vehicle is past
its last pose, the moment the controller commands 0 and reports the goal reached.
"""

import math

from lhd_smpc.path import distinct_indices, DUPLICATE_DISTANCE, ReferencePath
from lhd_smpc.validation import finite_number
import numpy as np

CLOSED_CHOICES = ('auto', 'true', 'false')
# A last pose within this of the first closes the path (closed: auto) [m]: a few pose spacings of
# a published loop, far below the size of any loop a loader drives.
DEFAULT_CLOSED_TOLERANCE = 1.0
# The largest turn of the travel direction across the seam of an auto-detected loop [rad].
SEAM_ANGLE = math.pi / 2
# A loop needs at least this many distinct poses.
MIN_LOOP_POSES = 3


def _angle_between(a, b):
    """Return the angle between two planar vectors [rad], in [0, pi]."""
    return abs(math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))


def closed_of(xy, closed='auto', tolerance=DEFAULT_CLOSED_TOLERANCE):
    """
    Decide whether poses in travel order form a loop (see the module docstring).

    :param xy: positions in travel order, shape (N, 2) [m]
    :param closed: ``'auto'``, ``'true'`` or ``'false'`` (or a bool, which forces)
    :param tolerance: ``'auto'``: a last pose at most this far from the first closes [m]
    :return: ``(closed, reason)``, the reason a sentence for the log
    :raises ValueError: an unknown ``closed`` or a bad ``tolerance``, naming it
    """
    if isinstance(closed, bool):
        closed = 'true' if closed else 'false'
    if closed not in CLOSED_CHOICES:
        raise ValueError(f'closed: expected one of {", ".join(CLOSED_CHOICES)}, got {closed!r}')
    tolerance = finite_number('closed_tolerance', tolerance, 0.0)
    if closed != 'auto':
        return closed == 'true', f'{"closed" if closed == "true" else "open"} (closed: {closed})'
    xy = np.asarray(xy, dtype=float)
    points = xy[distinct_indices(xy)]
    gap_vector = points[0] - points[-1]
    gap = math.hypot(*gap_vector)
    repeated = gap <= DUPLICATE_DISTANCE * 10
    if repeated:
        points = points[:-1]
    if len(points) < MIN_LOOP_POSES:
        return False, f'open (closed: auto; {len(points)} distinct poses, a loop needs ' \
                      f'{MIN_LOOP_POSES})'
    if not repeated and gap > tolerance:
        return False, f'open (closed: auto; the last pose is {gap:.3g} m from the first, more ' \
                      f'than closed_tolerance {tolerance:g} m)'
    into_seam, out_of_seam = points[-1] - points[-2], points[1] - points[0]
    turns = [_angle_between(into_seam, out_of_seam)]
    if not repeated:
        turns += [_angle_between(into_seam, gap_vector), _angle_between(gap_vector, out_of_seam)]
    if max(turns) > SEAM_ANGLE:
        return False, f'open (closed: auto; the end is near the start but the travel direction ' \
                      f'turns by {math.degrees(max(turns)):.0f} deg there)'
    how = 'repeats the first pose' if repeated else f'is {gap:.3g} m from the first'
    return True, f'closed (closed: auto; the last pose {how})'


def path_from_poses(xy, yaw, closed='auto', tolerance=DEFAULT_CLOSED_TOLERANCE):
    """
    Rebuild a path from poses (:meth:`ReferencePath.from_poses`), closed as :func:`closed_of`.

    A loop without the repeated first pose gets it (the seam becomes one more interval).

    :return: ``(path, reason)``
    :raises ValueError: as :func:`closed_of` and :meth:`ReferencePath.from_poses`
    """
    is_closed, reason = closed_of(xy, closed, tolerance)
    return ReferencePath.from_poses(xy, yaw, closed=is_closed), reason
