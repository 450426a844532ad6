"""
Pure pursuit with the articulated inverse kinematics: the geometric baseline for the report.

The lookahead point is the point of the reference preview (the ``tracking_reference`` poses) at
the distance ``L_d`` from the front axle, found along the preview polyline. The arc from the
front axle, tangent to its course ``theta_f + beta_hat``, through that point has the curvature
``kappa = 2 sin(eta) / L_d``, with ``eta`` the angle from the course to the point. The steady
articulation ``gamma*`` of that curvature at the estimated slip (``kappa_ss(gamma*) = kappa``,
eq. 14 with ``u = 0``) is the target, clipped to the articulation bounds, and the articulation
rate command is ``u = k_gamma (gamma* - gamma)``, saturated to the rate bound and so that
``gamma`` stays within its bounds over the period.
"""

from dataclasses import dataclass
import math

from lhd_smpc import vehicle
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.validation import finite_number, MAX_SLIP_ESTIMATE, plausible
import numpy as np


@dataclass(frozen=True)
class PurePursuitSettings:
    """
    Tuning of the pure-pursuit baseline.

    :param lookahead: lookahead distance ``L_d`` [m]
    :param pursuit_gain: articulation gain ``k_gamma`` of ``u = k_gamma (gamma* - gamma)`` [1/s]
    :param control_period: control period the command is held for [s]
    :raises ValueError: naming the field
    """

    lookahead: float = 2.0
    pursuit_gain: float = 2.0
    control_period: float = 0.2

    def __post_init__(self):
        for name in ('lookahead', 'pursuit_gain', 'control_period'):
            finite_number(name, getattr(self, name), 0.0, strict=True)


@dataclass
class PursuitResult:
    """
    One pure-pursuit step.

    :param u: articulation rate command [rad/s], finite
    :param curvature: target curvature ``kappa`` [1/m]
    :param gamma_target: steady articulation ``gamma*`` after clipping [rad]
    :param lookahead_point: the pursued point (2,) [m]
    :param saturated: the command or the target was clipped
    """

    u: float
    curvature: float
    gamma_target: float
    lookahead_point: np.ndarray
    saturated: bool


def lookahead_point(position, reference_xy, distance):
    """
    Return the first point of the polyline at ``distance`` from ``position``.

    Walks the segments from the start and returns the first crossing of the circle of radius
    ``distance``; when the whole polyline lies inside the circle, its last point; when it lies
    outside (the vehicle is far off the path), its point nearest to ``position``.

    :param position: (2,) [m]
    :param reference_xy: (K, 2), K >= 1 [m]
    :raises ValueError: an empty or non-finite polyline
    """
    points = np.asarray(reference_xy, dtype=float)
    p = np.asarray(position, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 1 \
            or not np.all(np.isfinite(points)):
        raise ValueError('reference_xy: expected a non-empty (K, 2) array of finite points')
    radii = np.hypot(*(points - p).T)
    if radii.min() >= distance:
        return points[int(np.argmin(radii))].copy()
    for k in range(points.shape[0] - 1):
        if radii[k] < distance <= radii[k + 1]:
            a, d = points[k] - p, points[k + 1] - points[k]
            qa, qb, qc = d @ d, 2.0 * (a @ d), a @ a - distance ** 2
            t = (-qb + math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa)
            return points[k] + min(max(t, 0.0), 1.0) * d
    return points[-1].copy()


class PurePursuit:
    """
    The pure-pursuit baseline.

    :param settings: :class:`PurePursuitSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    """

    def __init__(self, settings=None, params=None):
        self.settings = settings if settings is not None else PurePursuitSettings()
        self.params = params if params is not None else vehicle.VehicleParams()

    def step(self, pose, gamma, reference_xy, alpha_hat=0.0, beta_hat=0.0):
        """
        Return the :class:`PursuitResult` for the front-axle pose ``(x, y, theta_f)``.

        :param reference_xy: the preview points (K, 2) in the pose's frame [m]
        :raises ValueError: a non-finite argument, or a slip beyond
            :data:`~lhd_smpc.validation.MAX_SLIP_ESTIMATE`
        """
        x, y, theta = (float(v) for v in pose)
        values = (x, y, theta, float(gamma), float(alpha_hat), float(beta_hat))
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f'pose, gamma, alpha_hat, beta_hat: must be finite, got {values}')
        plausible('alpha_hat', alpha_hat, MAX_SLIP_ESTIMATE)
        plausible('beta_hat', beta_hat, MAX_SLIP_ESTIMATE)
        s, p = self.settings, self.params
        target = lookahead_point((x, y), reference_xy, s.lookahead)
        dx, dy = target[0] - x, target[1] - y
        chord = math.hypot(dx, dy)
        eta = wrap_angle(math.atan2(dy, dx) - (theta + beta_hat))
        curvature = 2.0 * math.sin(eta) / max(chord, 1e-6)
        reachable = vehicle.steady_state_curvature(
            np.array([p.gamma_min, p.gamma_max]), alpha_hat, beta_hat, p)
        clipped_curvature = min(max(curvature, reachable[0]), reachable[1])
        gamma_star = float(vehicle.steady_articulation(clipped_curvature, alpha_hat, beta_hat,
                                                       p))
        clipped = min(max(gamma_star, p.gamma_min), p.gamma_max)
        raw = s.pursuit_gain * (clipped - gamma)
        u = vehicle.saturate_rate(gamma, raw, s.control_period, p)
        saturated = clipped_curvature != curvature or abs(u - raw) > 1e-12
        return PursuitResult(u=float(u), curvature=curvature, gamma_target=clipped,
                             lookahead_point=target, saturated=bool(saturated))
