"""Planar geometry shared by the core: angle wrapping and yaw/quaternion conversion."""

import math

import numpy as np


def wrap_angle(angle):
    """
    Wrap an angle (scalar or array) to the interval (-pi, pi].

    :param angle: angle(s) [rad]
    :return: the wrapped angle(s), same shape and kind as the input
    """
    if type(angle) is float or np.ndim(angle) == 0:
        wrapped = math.remainder(float(angle), 2.0 * math.pi)
        return math.pi if wrapped == -math.pi else wrapped
    wrapped = np.remainder(np.asarray(angle, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    return np.where(wrapped == -math.pi, math.pi, wrapped)


def yaw_to_quaternion(yaw):
    """Return the unit quaternion (x, y, z, w) of a rotation by ``yaw`` about z."""
    half = 0.5 * float(yaw)
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_to_yaw(x, y, z, w, tolerance=1e-3):
    """
    Return the yaw [rad] of a quaternion, refusing one that is not a unit quaternion.

    :param tolerance: allowed deviation of the quaternion's norm from 1
    :raises ValueError: ``quaternion`` is non-finite or its norm differs from 1 by more than
        ``tolerance``
    """
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm):
        raise ValueError('quaternion: non-finite component')
    if abs(norm - 1.0) > tolerance:
        raise ValueError(f'quaternion: norm {norm:.6g} is not 1 (tolerance {tolerance:g})')
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
