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

In reverse (a negative ``speed``) the rear axle leads, and pursuing with the trailing front
axle is unstable (the non-minimum-phase zero of :mod:`lhd_smpc.direction`; the vehicle leaves a
reverse arc). The pursuit then runs from the rear axle (eqs. 3, 4): the lookahead point at
``L_d`` from it along the preview, ``eta`` from its travel direction ``theta_r + pi``, the arc's
curvature along the rear heading ``kappa_r = -2 sin(eta) / L_d`` (the travel runs against the
heading), and the articulation of that rear-axle curvature in a steady turn,
``sin(gamma) / (l_r cos(gamma) + l_f)``: the front axle's formula with the bodies swapped (the
two axles circle one centre), at zero slip. The rear axle runs a little inside the front axle's
path on a bend, ``(l_r^2 - l_f^2) / (2 R)`` (1.2 cm at R = 12 m).

With an actuator (``actuator_time_constant`` ``tau``, ``actuator_delay`` ``d``) or a late
measurement, the pose and articulation are first predicted from the measurement's stamp to the
instant the new command takes effect, through the commands already sent
(:class:`lhd_smpc.actuator.DelayCompensation`, eqs. 9, 10, 14 with the estimated slip), and the
rate law acts on the articulation the lag is heading for, ``gamma + tau r``: its derivative is
the command itself, so the lag drops out of the loop.

Told nothing, pure pursuit identifies the actuator online as the switching MPC does (the same
:class:`lhd_smpc.identification.OnlineIdentification`, ``actuator_identification``, on by
default): it keeps its commands and the measured rates
(:meth:`~lhd_smpc.identification.IdentifiesActuator.observe_rate`), fits every
``IDENTIFICATION_PERIOD`` once a step's command is out
(:meth:`~lhd_smpc.identification.IdentifiesActuator.after_step`) and uses the identified lag and
dead time for the prediction and the lead ``tau r`` above from the next step on; the first
estimate at once, its fit made in the step
(:meth:`~lhd_smpc.identification.IdentifiesActuator.first_fit`).
"""

from dataclasses import dataclass
import math

from lhd_smpc import vehicle
from lhd_smpc.actuator import ActuatorParams, DelayCompensation, lag_response
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.identification import IdentifiesActuator, OnlineIdentification
from lhd_smpc.validation import finite_number, MAX_SLIP_ESTIMATE, plausible
import numpy as np


@dataclass(frozen=True)
class PurePursuitSettings:
    """
    Tuning of the pure-pursuit baseline.

    :param lookahead: lookahead distance ``L_d`` [m]
    :param pursuit_gain: articulation gain ``k_gamma`` of ``u = k_gamma (gamma* - gamma)`` [1/s]
    :param control_period: control period the command is held for [s]
    :param actuator_time_constant: lag ``tau`` of the articulation actuator [s]
    :param actuator_delay: dead time ``d`` of the articulation actuator [s]
    :param actuator_identification: replace the two above by the values identified online
        (:class:`lhd_smpc.identification.OnlineIdentification`) once identified
    :raises ValueError: naming the field
    """

    lookahead: float = 2.0
    pursuit_gain: float = 2.0
    control_period: float = 0.2
    actuator_time_constant: float = 0.0
    actuator_delay: float = 0.0
    actuator_identification: bool = True

    def __post_init__(self):
        for name in ('lookahead', 'pursuit_gain', 'control_period'):
            finite_number(name, getattr(self, name), 0.0, strict=True)
        for name in ('actuator_time_constant', 'actuator_delay'):
            finite_number(name, getattr(self, name), 0.0)
        if not isinstance(self.actuator_identification, bool):
            raise ValueError(f'actuator_identification: expected a bool, got '
                             f'{self.actuator_identification!r}')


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


class PurePursuit(IdentifiesActuator):
    """
    The pure-pursuit baseline.

    :param settings: :class:`PurePursuitSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    """

    def __init__(self, settings=None, params=None):
        self.settings = settings if settings is not None else PurePursuitSettings()
        self.params = params if params is not None else vehicle.VehicleParams()
        p = self.params
        # The vehicle seen from its rear axle: the bodies swapped (for reverse).
        self._swapped = vehicle.VehicleParams(l_f=p.l_r, l_r=p.l_f, gamma_min=p.gamma_min,
                                              gamma_max=p.gamma_max,
                                              gamma_rate_max=p.gamma_rate_max, speed=p.speed)

        self.compensation = DelayCompensation(ActuatorParams(
            self.settings.actuator_time_constant, self.settings.actuator_delay))
        self.identification = OnlineIdentification(self.params)
        self.steps = 0

    @property
    def identifying(self):
        """Return whether the identified actuator is used (``actuator_identification``)."""
        return self.settings.actuator_identification

    def use_actuator(self, actuator):
        """Use the identified ``actuator`` (:class:`~lhd_smpc.actuator.ActuatorParams`)."""
        self.compensation.set_params(actuator)

    def step(self, pose, gamma, reference_xy, alpha_hat=0.0, beta_hat=0.0, speed=None,
             now=None, measured_at=None):
        """
        Return the :class:`PursuitResult` for the front-axle pose ``(x, y, theta_f)``.

        :param reference_xy: the preview points (K, 2) in the pose's frame [m]
        :param speed: signed front speed [m/s] (default the nominal): for the delay prediction,
            and negative: reverse, pursued from the rear axle
        :param now: time of the command [s] (default steps times the period)
        :param measured_at: stamp of the pose [s] (default ``now``)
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
        if now is None:
            now = self.steps * s.control_period
        stamp = now if measured_at is None else measured_at
        speed = p.speed if speed is None else float(speed)
        self.first_fit(now)
        lead = 0.0  # tau r: how far the lag will still move the articulation
        if self.compensation.needed or stamp < now:
            x, y, theta, gamma, lead = self._predict((x, y, theta, float(gamma)), speed,
                                                     alpha_hat, beta_hat, stamp, now)
        result = self._pursue(x, y, theta, gamma, lead, reference_xy, alpha_hat, beta_hat,
                              speed)
        self.compensation.record(now, result.u)
        self.identification.command(now, result.u)
        self.steps += 1
        return result

    def _predict(self, state, speed, alpha_hat, beta_hat, stamp, now):
        """Return ``(x, y, theta, gamma, tau r)`` when the new command takes effect."""
        compensation = self.compensation
        tau = compensation.params.time_constant
        start, _ = compensation.interval(stamp, now)
        rate = compensation.rate_at(start)
        for duration, command in compensation.segments(start, now):
            rate, mean = lag_response(rate, command, duration, tau)
            state, _ = vehicle.integrate(state, speed, mean, alpha_hat, beta_hat, duration,
                                         self.params)
        x, y, theta, gamma = (float(v) for v in state)
        return x, y, theta, gamma, tau * rate

    def _pursue(self, x, y, theta, gamma, lead, reference_xy, alpha_hat, beta_hat, speed):
        s, p = self.settings, self.params
        if float(speed) < 0.0:
            x, y, theta = (float(v) for v in vehicle.rear_pose((x, y, theta, gamma), p))
            theta += math.pi  # the rear axle's travel direction
            alpha_hat = beta_hat = 0.0
            p = self._swapped
        target = lookahead_point((x, y), reference_xy, s.lookahead)
        dx, dy = target[0] - x, target[1] - y
        chord = math.hypot(dx, dy)
        eta = wrap_angle(math.atan2(dy, dx) - (theta + beta_hat))
        curvature = 2.0 * math.sin(eta) / max(chord, 1e-6)
        if p is self._swapped:
            curvature = -curvature  # along the rear heading
        reachable = vehicle.steady_state_curvature(
            np.array([p.gamma_min, p.gamma_max]), alpha_hat, beta_hat, p)
        clipped_curvature = min(max(curvature, reachable[0]), reachable[1])
        gamma_star = float(vehicle.steady_articulation(clipped_curvature, alpha_hat, beta_hat,
                                                       p))
        clipped = min(max(gamma_star, p.gamma_min), p.gamma_max)
        raw = s.pursuit_gain * (clipped - gamma - lead)
        u = vehicle.saturate_rate(gamma, raw, s.control_period, p)
        saturated = clipped_curvature != curvature or abs(u - raw) > 1e-12
        return PursuitResult(u=float(u), curvature=curvature, gamma_target=clipped,
                             lookahead_point=target, saturated=bool(saturated))
