"""
Kinematics of a center-articulated vehicle with slip (Nayl et al., MED 2012, §II).

State ``[x_f, y_f, theta_f, gamma]``: the front axle's position [m] and heading [rad] in the
fixed frame, and the articulation angle ``gamma = theta_f - theta_r`` [rad]. Inputs: the front
speed ``v`` [m/s] and the articulation rate ``u = dgamma/dt`` [rad/s]. Slip: ``beta`` is the front
(tractor) slip angle and ``alpha`` the rear (trailer) one [rad], the angle between each axle's
velocity and its body's heading.

The equations, with ``D = l_f cos(gamma - alpha) + l_r cos(alpha)``:

- eq. 9, 10: ``dx_f/dt = v cos(theta_f + beta)``, ``dy_f/dt = v sin(theta_f + beta)``
- eq. 14: ``dtheta_f/dt = (v sin(gamma + beta - alpha) + l_r u cos(alpha)) / D``
- ``dgamma/dt = u``

With ``alpha = beta = 0`` this is eq. 7 (and eqs. 1, 2). The rear axle follows from eqs. 3, 4.
"""

from dataclasses import dataclass
import math

import numpy as np

STATE_SIZE = 4
X, Y, THETA, GAMMA = range(STATE_SIZE)


@dataclass(frozen=True)
class VehicleParams:
    """
    Geometry and limits of the articulated vehicle (paper §IV defaults).

    :param l_f: front body length, front axle to the hinge [m]
    :param l_r: rear body length, hinge to the rear axle [m]
    :param gamma_min: lower articulation bound [rad]
    :param gamma_max: upper articulation bound [rad]
    :param gamma_rate_max: articulation rate bound ``|u| <= gamma_rate_max`` [rad/s]
    :param speed: nominal front speed [m/s]
    :raises ValueError: naming the field, for a non-finite value, a non-positive length or
        rate bound, or ``gamma_min >= gamma_max``
    """

    l_f: float = 0.6
    l_r: float = 0.8
    gamma_min: float = -0.785
    gamma_max: float = 0.785
    gamma_rate_max: float = 0.5
    speed: float = 2.0

    def __post_init__(self):
        for name in ('l_f', 'l_r', 'gamma_min', 'gamma_max', 'gamma_rate_max', 'speed'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f'{name}: expected a number, got {value!r}')
            if not math.isfinite(value):
                raise ValueError(f'{name}: must be finite, got {value!r}')
        for name in ('l_f', 'l_r', 'gamma_rate_max'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'{name}: must be > 0, got {getattr(self, name)!r}')
        if self.gamma_min >= self.gamma_max:
            raise ValueError(
                f'gamma_min: must be below gamma_max, got {self.gamma_min!r} >= '
                f'{self.gamma_max!r}')
        if not (-math.pi / 2 < self.gamma_min and self.gamma_max < math.pi / 2):
            raise ValueError('gamma_min, gamma_max: the articulation must stay in (-pi/2, pi/2)')

    @property
    def wheelbase(self):
        """Sum of the body lengths ``l_f + l_r`` [m]."""
        return self.l_f + self.l_r


def hinge_denominator(gamma, alpha, params):
    """``D = l_f cos(gamma - alpha) + l_r cos(alpha)``, the denominator of eq. 14 [m]."""
    return params.l_f * np.cos(gamma - alpha) + params.l_r * np.cos(alpha)


def yaw_rate(gamma, speed, gamma_rate, alpha, beta, params):
    """
    Front body yaw rate ``dtheta_f/dt`` of eq. 14 (eq. 7 at zero slip) [rad/s].

    Accepts scalars or broadcastable arrays.
    """
    numerator = speed * np.sin(gamma + beta - alpha) + params.l_r * gamma_rate * np.cos(alpha)
    return numerator / hinge_denominator(gamma, alpha, params)


def state_derivative(state, speed, gamma_rate, alpha, beta, params):
    """
    Time derivative of ``[x_f, y_f, theta_f, gamma]`` (eqs. 9, 10, 14).

    :param state: array of shape (4,) or (..., 4)
    :return: array of the same shape
    """
    state = np.asarray(state, dtype=float)
    theta = state[..., THETA]
    gamma = state[..., GAMMA]
    course = theta + beta
    derivative = np.empty(np.broadcast_shapes(state.shape, np.shape(speed) + (STATE_SIZE,)))
    derivative[..., X] = speed * np.cos(course)
    derivative[..., Y] = speed * np.sin(course)
    derivative[..., THETA] = yaw_rate(gamma, speed, gamma_rate, alpha, beta, params)
    derivative[..., GAMMA] = gamma_rate
    return derivative


def saturate_rate(gamma, gamma_rate, dt, params):
    """
    Clip the articulation rate to its bound, and so that ``gamma`` ends the step in bounds.

    Because ``dgamma/dt = u`` is held over the step, the clipped rate keeps ``gamma`` inside
    ``[gamma_min, gamma_max]`` exactly, with no clamping of the state afterwards.
    """
    rate = min(max(gamma_rate, -params.gamma_rate_max), params.gamma_rate_max)
    low = (params.gamma_min - gamma) / dt
    high = (params.gamma_max - gamma) / dt
    return min(max(rate, min(low, 0.0)), max(high, 0.0))


def _derivative_scalar(theta, gamma, v, u, alpha, beta, l_f, l_r, cos_alpha):
    course = theta + beta
    denominator = l_f * math.cos(gamma - alpha) + l_r * cos_alpha
    omega = (v * math.sin(gamma + beta - alpha) + l_r * u * cos_alpha) / denominator
    return v * math.cos(course), v * math.sin(course), omega


def rk4_step(state, speed, gamma_rate, alpha, beta, dt, params):
    """
    One classical Runge-Kutta step of eqs. 9, 10, 14 with the inputs and slip held.

    The articulation rate is saturated first (:func:`saturate_rate`), so the returned ``gamma``
    respects its bounds.

    :param state: ``[x_f, y_f, theta_f, gamma]``
    :param dt: step [s], > 0
    :return: ``(next_state, applied_rate)``: the new state as an array of shape (4,) and the
        articulation rate actually applied [rad/s]
    """
    x, y, theta, gamma = (float(value) for value in state)
    x, y, theta, gamma, u = _rk4(x, y, theta, gamma, float(speed), float(gamma_rate),
                                 float(alpha), float(beta), float(dt), params)
    return np.array((x, y, theta, gamma)), u


def _rk4(x, y, theta, gamma, v, u, alpha, beta, dt, params):
    u = saturate_rate(gamma, u, dt, params)
    l_f, l_r = params.l_f, params.l_r
    cos_alpha = math.cos(alpha)
    half = 0.5 * dt
    k1x, k1y, k1t = _derivative_scalar(theta, gamma, v, u, alpha, beta, l_f, l_r, cos_alpha)
    k2x, k2y, k2t = _derivative_scalar(theta + half * k1t, gamma + half * u, v, u, alpha, beta,
                                       l_f, l_r, cos_alpha)
    k3x, k3y, k3t = _derivative_scalar(theta + half * k2t, gamma + half * u, v, u, alpha, beta,
                                       l_f, l_r, cos_alpha)
    k4x, k4y, k4t = _derivative_scalar(theta + dt * k3t, gamma + dt * u, v, u, alpha, beta,
                                       l_f, l_r, cos_alpha)
    sixth = dt / 6.0
    x += sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
    y += sixth * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
    theta += sixth * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    gamma += dt * u
    return x, y, theta, gamma, u


def integrate(state, speed, gamma_rate, alpha, beta, duration, params, dt=0.01):
    """
    Integrate over ``duration`` with the inputs and slip held, in RK4 steps of at most ``dt``.

    :return: ``(next_state, mean_applied_rate)``
    :raises ValueError: ``duration`` negative or ``dt`` not positive
    """
    if not duration >= 0.0:
        raise ValueError(f'duration: must be >= 0, got {duration!r}')
    if not dt > 0.0:
        raise ValueError(f'dt: must be > 0, got {dt!r}')
    steps = max(1, math.ceil(duration / dt - 1e-9))
    step = duration / steps
    x, y, theta, gamma = (float(value) for value in state)
    v, u, a, b = float(speed), float(gamma_rate), float(alpha), float(beta)
    applied = 0.0
    if duration == 0.0:
        return np.array((x, y, theta, gamma)), 0.0
    for _ in range(steps):
        x, y, theta, gamma, u_step = _rk4(x, y, theta, gamma, v, u, a, b, step, params)
        applied += u_step
    return np.array((x, y, theta, gamma)), applied / steps


def rear_pose(state, params):
    """
    Rear axle pose ``(x_r, y_r, theta_r)`` from the front pose (eqs. 3, 4).

    ``theta_r = theta_f - gamma``; the hinge is ``l_f`` behind the front axle.
    """
    state = np.asarray(state, dtype=float)
    theta_f = state[..., THETA]
    theta_r = theta_f - state[..., GAMMA]
    x_r = state[..., X] - params.l_f * np.cos(theta_f) - params.l_r * np.cos(theta_r)
    y_r = state[..., Y] - params.l_f * np.sin(theta_f) - params.l_r * np.sin(theta_r)
    return x_r, y_r, theta_r


def steady_state_curvature(gamma, alpha, beta, params):
    """
    Curvature of the front axle's path in a steady turn (eq. 14 with ``u = 0``, over ``v``).

    ``kappa_ss = sin(gamma + beta - alpha) / D`` [1/m]; the path is that of the course
    ``theta_f + beta``, which turns at the yaw rate when the slip is constant.
    """
    return np.sin(gamma + beta - alpha) / hinge_denominator(gamma, alpha, params)


def curvature_sensitivity(gamma, alpha, beta, params):
    """``d kappa_ss / d gamma`` at fixed slip [1/(m rad)]."""
    denominator = hinge_denominator(gamma, alpha, params)
    return (np.cos(gamma + beta - alpha) * denominator
            + np.sin(gamma + beta - alpha) * params.l_f * np.sin(gamma - alpha)) / denominator ** 2


def articulation_gain(gamma, alpha, params):
    """``g = l_r cos(alpha) / D``: the yaw rate per unit articulation rate in eq. 14 [-]."""
    return params.l_r * np.cos(alpha) / hinge_denominator(gamma, alpha, params)


def steady_articulation(curvature, alpha, beta, params, iterations=4):
    """
    Articulation ``gamma*`` whose steady turn has the given curvature: ``kappa_ss = kappa``.

    Newton's method from ``(l_f + l_r) kappa - (beta - alpha)``; accepts arrays. The result is
    not clipped to the articulation bounds.
    """
    curvature = np.asarray(curvature, dtype=float)
    gamma = params.wheelbase * curvature - (beta - alpha)
    for _ in range(iterations):
        residual = steady_state_curvature(gamma, alpha, beta, params) - curvature
        gamma = gamma - residual / curvature_sensitivity(gamma, alpha, beta, params)
    return gamma
