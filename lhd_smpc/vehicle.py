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

from lhd_smpc.actuator import Actuator, ActuatorParams
from lhd_smpc.validation import finite_number, NUMPY_REALS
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
            finite_number(name, getattr(self, name))
        for name in ('l_f', 'l_r', 'gamma_rate_max'):
            finite_number(name, getattr(self, name), 0.0, strict=True)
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


def _trig(*values):
    """``math`` for Python floats (no numpy per-call cost), else ``numpy``."""
    for value in values:
        if not isinstance(value, (float, int)):
            return np
    return math


def _numerator(sin_turn, cos_alpha, speed, gamma_rate, params):
    return speed * sin_turn + params.l_r * gamma_rate * cos_alpha


def _denominator(cos_hinge, cos_alpha, params):
    return params.l_f * cos_hinge + params.l_r * cos_alpha


def hinge_denominator(gamma, alpha, params):
    """
    ``D = l_f cos(gamma - alpha) + l_r cos(alpha)``, the denominator of eq. 14 [m].

    Python floats or broadcastable arrays.
    """
    cos = _trig(gamma, alpha).cos
    return _denominator(cos(gamma - alpha), cos(alpha), params)


def yaw_rate_parts(sin_turn, cos_hinge, cos_alpha, speed, gamma_rate, params):
    """
    Return eq. 14's numerator ``N`` and denominator ``D`` from the sines and cosines in them.

    ``N = v sin(gamma + beta - alpha) + l_r u cos(alpha)`` and ``D`` (:func:`hinge_denominator`)
    given ``sin(gamma + beta - alpha)``, ``cos(gamma - alpha)`` and ``cos(alpha)``: the yaw rate
    ``N / D`` of :func:`yaw_rate` for a caller that has the trigonometric terms already (the
    EKF's batched process model, :func:`lhd_smpc.estimation.process.yaw_rate_gradient`).
    """
    return (_numerator(sin_turn, cos_alpha, speed, gamma_rate, params),
            _denominator(cos_hinge, cos_alpha, params))


def yaw_rate(gamma, speed, gamma_rate, alpha, beta, params, denominator=None):
    """
    Front body yaw rate ``dtheta_f/dt`` of eq. 14 (eq. 7 at zero slip) [rad/s].

    ``(v sin(gamma + beta - alpha) + l_r u cos(alpha)) / D``, ``D`` of
    :func:`hinge_denominator`. The one implementation of eq. 14: the simulator, the steady
    turn and the EKF's process model (:mod:`lhd_smpc.estimation.process`) use it. Python
    floats (computed with ``math``) or broadcastable arrays.

    :param denominator: ``D`` if the caller has it already, else ``None``
    """
    # _trig written out: this runs three times per step of the simulator.
    if isinstance(gamma, float) and isinstance(alpha, float) and isinstance(beta, float) and \
            isinstance(speed, (float, int)) and isinstance(gamma_rate, (float, int)):
        sin, cos = math.sin, math.cos
    else:
        sin, cos = np.sin, np.cos
    cos_alpha = cos(alpha)
    numerator = _numerator(sin(gamma + beta - alpha), cos_alpha, speed, gamma_rate, params)
    if denominator is None:
        denominator = _denominator(cos(gamma - alpha), cos_alpha, params)
    return numerator / denominator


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
    # min(max(gamma_rate, -limit), limit), then min(max(rate, min(low, 0)), max(high, 0)),
    # each min and max written as the comparison it makes (the same result, NaN included:
    # ``max(a, b)`` is ``b if b > a else a``), about twice as fast: this runs every step.
    limit = params.gamma_rate_max
    rate = -limit if -limit > gamma_rate else gamma_rate
    rate = limit if limit < rate else rate
    low = (params.gamma_min - gamma) / dt
    high = (params.gamma_max - gamma) / dt
    low = 0.0 if 0.0 < low else low
    high = 0.0 if 0.0 > high else high
    rate = low if low > rate else rate
    return high if high < rate else rate


def rk4_step(state, speed, gamma_rate, alpha, beta, dt, params):
    """
    One classical Runge-Kutta step of eqs. 9, 10, 14 with the inputs and slip held.

    The articulation rate is saturated first (:func:`saturate_rate`), so the returned ``gamma``
    respects its bounds; when ``gamma`` reaches a bound inside the step, the step is split at
    that instant (rate, then zero), which keeps the step 4th-order accurate.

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
    """
    One RK4 step with the rate saturated; return ``(x, y, theta, gamma, mean applied rate)``.

    When the articulation reaches a bound inside the step, the step is split there: the rate
    acts until ``gamma`` meets the bound, then zero, so the heading stays 4th-order accurate
    across the stop. The mean applied rate equals :func:`saturate_rate`'s clipped rate.
    """
    rate = min(max(u, -params.gamma_rate_max), params.gamma_rate_max)
    end = gamma + dt * rate
    if rate > 0.0 and gamma <= params.gamma_max < end:
        bound = params.gamma_max
    elif rate < 0.0 and end < params.gamma_min <= gamma:
        bound = params.gamma_min
    else:
        rate = saturate_rate(gamma, rate, dt, params)
        x, y, theta, _ = _rk4_pose(x, y, theta, gamma, v, rate, alpha, beta, dt, params)
        return x, y, theta, gamma + dt * rate, rate
    reach = (bound - gamma) / rate
    if reach > 0.0:
        x, y, theta, _ = _rk4_pose(x, y, theta, gamma, v, rate, alpha, beta, reach, params)
    x, y, theta, _ = _rk4_pose(x, y, theta, bound, v, 0.0, alpha, beta, dt - reach, params)
    return x, y, theta, bound, (bound - gamma) / dt


def _rk4_pose(x, y, theta, gamma, v, u, alpha, beta, dt, params, start_rate=None):
    """
    One classical Runge-Kutta step of the pose (eqs. 9, 10, 14) with the inputs and slip held.

    The yaw rate of eq. 14 (:func:`yaw_rate`) at the start, middle and end of the step (stages
    2 and 3 share the middle articulation, so their yaw rates are one).

    :param start_rate: the yaw rate at the start if known (the end rate of the step before,
        with the same slip and rate), else ``None``
    :return: ``(x, y, theta, end_rate)``: the pose after ``dt`` and the yaw rate there
    """
    cos, sin = math.cos, math.sin
    half = 0.5 * dt
    k1t = yaw_rate(gamma, v, u, alpha, beta, params) if start_rate is None else start_rate
    course = theta + beta
    k1x, k1y = v * cos(course), v * sin(course)
    k2t = yaw_rate(gamma + half * u, v, u, alpha, beta, params)
    course = theta + half * k1t + beta
    k2x, k2y = v * cos(course), v * sin(course)
    course = theta + half * k2t + beta
    k3x, k3y = v * cos(course), v * sin(course)
    k4t = yaw_rate(gamma + dt * u, v, u, alpha, beta, params)
    course = theta + dt * k2t + beta
    k4x, k4y = v * cos(course), v * sin(course)
    sixth = dt / 6.0
    x += sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
    y += sixth * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
    theta += sixth * (k1t + 2.0 * k2t + 2.0 * k2t + k4t)
    return x, y, theta, k4t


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

    ``kappa_ss = sin(gamma + beta - alpha) / D`` [1/m] (:func:`yaw_rate` at ``v = 1``, ``u =
    0``); the path is that of the course ``theta_f + beta``, which turns at the yaw rate when
    the slip is constant.
    """
    return yaw_rate(gamma, 1.0, 0.0, alpha, beta, params)


def curvature_sensitivity(gamma, alpha, beta, params):
    """``d kappa_ss / d gamma`` at fixed slip [1/(m rad)] (:func:`steady_state_curvature`)."""
    trig = _trig(gamma, alpha, beta)
    denominator = hinge_denominator(gamma, alpha, params)
    return (trig.cos(gamma + beta - alpha) * denominator
            + trig.sin(gamma + beta - alpha) * params.l_f * trig.sin(gamma - alpha)) / (
                denominator ** 2)


def articulation_gain(gamma, alpha, params):
    """``g = l_r cos(alpha) / D``: the yaw rate per unit articulation rate in eq. 14 [-]."""
    return params.l_r * _trig(alpha).cos(alpha) / hinge_denominator(gamma, alpha, params)


def steady_articulation(curvature, alpha, beta, params, iterations=4):
    """
    Articulation ``gamma*`` whose steady turn has the given curvature: ``kappa_ss = kappa``.

    Newton's method from ``(l_f + l_r) kappa - (beta - alpha)``; accepts arrays. Where it has
    not converged (beyond about 1.9 1/m for the paper's vehicle no articulation reaches the
    curvature) it returns :func:`steady_articulation_closed_form`, the same root to rounding
    where there is one, else the articulation of the sharpest steady turn of that sign. The
    result is not clipped to the articulation bounds.
    """
    curvature = np.asarray(curvature, dtype=float)
    gamma = params.wheelbase * curvature - (beta - alpha)
    for _ in range(iterations):
        residual = steady_state_curvature(gamma, alpha, beta, params) - curvature
        gamma = gamma - residual / curvature_sensitivity(gamma, alpha, beta, params)
    converged = abs(residual) < 1e-6
    if np.all(converged):
        return gamma  # quadratically: the last step is far smaller still
    return np.where(converged, gamma,
                    steady_articulation_closed_form(curvature, alpha, beta, params))


def steady_articulation_closed_form(curvature, alpha, beta, params):
    """
    :func:`steady_articulation` in closed form (the same root; they agree to rounding).

    Accepts arrays (of curvature, and of the slips, broadcast); not clipped to the articulation
    bounds. The values are those of :func:`steady_articulations`, which evaluates the closed
    form on their Python floats.
    """
    kappa = np.asarray(curvature, dtype=float)
    if np.ndim(alpha) == 0 and np.ndim(beta) == 0:
        gamma = steady_articulations(kappa.ravel().tolist(), float(alpha), float(beta), params)
        return np.reshape(gamma, kappa.shape)
    kappa, alpha, beta = np.broadcast_arrays(kappa, np.asarray(alpha, dtype=float),
                                             np.asarray(beta, dtype=float))
    gamma = [steady_articulations([k], a, b, params)[0]
             for k, a, b in zip(kappa.ravel().tolist(), alpha.ravel().tolist(),
                                beta.ravel().tolist())]
    return np.reshape(gamma, kappa.shape)


def steady_articulations(curvatures, alpha, beta, params):
    """
    Return the closed-form ``gamma*`` of a list of curvatures, on Python floats.

    With ``phi = gamma + beta - alpha``, ``kappa_ss = kappa`` (eq. 14 with ``u = 0``) reads
    ``A sin(phi) - B cos(phi) = C`` with ``A = 1 - kappa l_f sin(beta)``, ``B = kappa l_f
    cos(beta)``, ``C = kappa l_r cos(alpha)``, so ``phi = atan2(B, A) + asin(C / hypot(A, B))``,
    the branch through ``gamma = alpha - beta`` at ``kappa = 0``. Where no articulation reaches
    the curvature (``|C| > hypot(A, B)``) it returns the articulation of the sharpest steady turn
    of that sign, the nearest curvature it can reach: ``d kappa_ss / d phi`` has the numerator
    ``l_f cos(beta) + l_r cos(alpha) cos(phi)``, zero at ``cos(phi) = -l_f cos(beta) / (l_r
    cos(alpha))``. This is the one place the closed form is written
    (:func:`steady_articulation_closed_form` takes it for arrays): for the dozen curvatures of
    an MPC preview several times faster than numpy.

    :param curvatures: a list of Python floats [1/m]
    :param alpha: rear slip, a Python float [rad]
    :param beta: front slip, a Python float [rad]
    :return: the list of ``gamma*`` [rad]
    """
    sin_beta, cos_beta = math.sin(beta), math.cos(beta)
    l_f, l_r_cos_alpha = params.l_f, params.l_r * math.cos(alpha)
    offset = beta - alpha
    atan2, hypot, asin = math.atan2, math.hypot, math.asin
    articulations = []
    for kappa in curvatures:
        reach = kappa * l_f
        a = 1.0 - reach * sin_beta
        b = reach * cos_beta
        ratio = kappa * l_r_cos_alpha / hypot(a, b)
        if -1.0 <= ratio <= 1.0:
            articulations.append(atan2(b, a) + asin(ratio) - offset)
        else:  # out of reach (NaN: NaN)
            sharpest = math.acos(min(max(-l_f * cos_beta / l_r_cos_alpha, -1.0), 1.0))
            sign = 1.0 if kappa > 0.0 else -1.0 if kappa < 0.0 else kappa
            articulations.append(sign * sharpest - offset)
    return articulations


def _zero_slip(t, x, y, distance):
    return 0.0, 0.0


class Simulator:
    """
    The simulated vehicle: true state, time, travelled distance and slip, advanced by RK4.

    The kinematics are those of eqs. 9, 10 and 14 (eq. 7 at zero slip) with the articulation
    rate saturated (:func:`saturate_rate`). The slip comes from a profile ``slip(t, x, y,
    distance) -> (alpha, beta)`` (see :mod:`lhd_smpc.slip`), held over every integration step
    at its value at the step's middle instant and travelled distance and the step's starting
    position: a switch in time or distance on a step boundary (the paper's switches every few
    tens of seconds) is exact, any other within one step ``dt``. A profile with a method
    ``held(t, distance) -> (alpha, beta, by, until)`` (:meth:`lhd_smpc.slip.PiecewiseSlip.held`)
    is asked again only when its slip may change. :attr:`alpha`, :attr:`beta` hold the slip
    acting now (the one the next step will use).

    :param params: vehicle geometry and limits (:class:`VehicleParams`; default the paper's)
    :param state: initial ``[x_f, y_f, theta_f, gamma]``; ``gamma`` inside its bounds
    :param speed: front speed ``v`` [m/s] (default ``params.speed``); may be changed later
    :param slip: slip profile callable, or ``None`` for zero slip
    :param dt: largest integration step [s]
    :param time: initial time [s]
    :param distance: initial travelled distance [m]
    :param actuator: :class:`lhd_smpc.actuator.ActuatorParams` of the articulation (dead time,
        lag); ``None`` or ideal: ``dgamma/dt = u``, the paper's plant. Otherwise the command
        goes through the dead time and the lag (:mod:`lhd_smpc.actuator`) before the rate and
        angle limits; the lag is integrated exactly per RK4 step (its mean rate over the step
        drives the step, so ``gamma`` is exact at every step's end) and the steps split where
        the delayed command changes.
    :raises ValueError: naming the argument, for a non-finite value, a state of the wrong
        shape, ``gamma`` out of bounds, ``dt <= 0`` or a ``slip`` that is not callable
    """

    def __init__(self, params=None, state=(0.0, 0.0, 0.0, 0.0), speed=None, slip=None,
                 dt=0.01, time=0.0, distance=0.0, actuator=None):
        self.params = VehicleParams() if params is None else params
        self.speed = self.params.speed if speed is None else speed
        self.dt = finite_number('dt', dt, 0.0, strict=True)
        self.slip = slip
        if actuator is not None and not isinstance(actuator, ActuatorParams):
            raise ValueError(f'actuator: expected ActuatorParams or None, got {actuator!r}')
        self.actuator = (None if actuator is None or actuator.ideal
                         else Actuator(actuator, self.params.gamma_rate_max))
        self.reset(state, time, distance)

    @property
    def speed(self):
        """Return the front speed ``v`` [m/s]."""
        return self._speed

    @speed.setter
    def speed(self, value):
        self._speed = finite_number('speed', value)

    @property
    def slip(self):
        """Return the slip profile: a callable of time, position and distance."""
        return self._slip

    @slip.setter
    def slip(self, profile):
        if profile is None:
            profile = _zero_slip
        if not callable(profile):
            raise ValueError(f'slip: expected a callable profile(t, x, y, distance), got '
                             f'{profile!r}')
        self._slip = profile
        if hasattr(self, '_x'):
            self._update_slip()

    def reset(self, state=None, time=0.0, distance=0.0):
        """Put the vehicle at ``state`` (default: where it is) at ``time``, ``distance``."""
        if state is None:
            state = self.state
        state = np.asarray(state, dtype=float)
        if state.shape != (STATE_SIZE,):
            raise ValueError(f'state: expected shape ({STATE_SIZE},), got {state.shape}')
        if not np.all(np.isfinite(state)):
            raise ValueError(f'state: must be finite, got {state.tolist()}')
        if not self.params.gamma_min <= state[GAMMA] <= self.params.gamma_max:
            raise ValueError(f'state: gamma {state[GAMMA]!r} outside [{self.params.gamma_min}, '
                             f'{self.params.gamma_max}]')
        for name, value in (('time', time), ('distance', distance)):
            finite_number(name, value, types=NUMPY_REALS)
        self._x, self._y, self._theta, self._gamma = (float(v) for v in state)
        self.time = float(time)
        self.distance = float(distance)
        self.gamma_rate = 0.0
        if getattr(self, 'actuator', None) is not None:
            self.actuator.reset()
        self._update_slip()

    def _update_slip(self):
        # The slip acting now: the one the next integration step will use.
        half = 0.5 * self.dt
        alpha, beta = self._slip(self.time + half, self._x, self._y,
                                 self.distance + abs(self._speed) * half)
        self.alpha, self.beta = float(alpha), float(beta)

    @property
    def state(self):
        """Return the true ``[x_f, y_f, theta_f, gamma]`` (a copy)."""
        return np.array((self._x, self._y, self._theta, self._gamma))

    def advance(self, gamma_rate, duration):
        """
        Drive for ``duration`` seconds with the articulation rate command held.

        :param gamma_rate: commanded ``u`` [rad/s]; saturated, never integrated when
            non-finite
        :param duration: [s], >= 0; integrated in equal RK4 steps of at most ``dt``
        :return: the mean articulation rate actually applied [rad/s]; the rate of the last
            step is kept in :attr:`gamma_rate`, the slip now acting in :attr:`alpha`,
            :attr:`beta`
        :raises ValueError: non-finite ``gamma_rate``, or ``duration`` negative or non-finite
        """
        u = float(gamma_rate)
        duration = float(duration)
        if not math.isfinite(u):
            raise ValueError(f'gamma_rate: must be finite, got {gamma_rate!r}')
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f'duration: must be finite and >= 0, got {duration!r}')
        if self.actuator is not None:
            return self._advance_actuated(u, duration)
        if duration == 0.0:
            return 0.0
        steps = max(1, math.ceil(duration / self.dt - 1e-9))
        step = duration / steps
        travel = abs(self._speed) * step
        x, y, theta, gamma = self._x, self._y, self._theta, self._gamma
        v, params, profile = self._speed, self.params, self._slip
        # A profile that tells how long its slip holds (ConstantSlip, PiecewiseSlip) is asked
        # again only when the step's middle passes that; any other is called every step.
        held = getattr(profile, 'held', None)
        by_time, until = True, -math.inf
        start_time, start_distance = self.time, self.distance
        applied = 0.0
        u_step = 0.0
        # _rk4 with saturate_rate written out for the usual step (no bound reached inside it):
        # the same operations in the same order. The rate clipped to its bound is the same in
        # every step.
        rate_max, gamma_min, gamma_max = params.gamma_rate_max, params.gamma_min, \
            params.gamma_max
        half, half_travel = 0.5 * step, 0.5 * travel
        clipped = min(max(u, -rate_max), rate_max)
        # The yaw rate at the start of a step: the last stage of the step before while the slip
        # and the applied rate stay the same, else None (compute it).
        k1t = None
        for k in range(steps):
            # The slip at the step's middle instant and travelled distance (for k = 0 the start
            # plus 0.0, the same value).
            if held is None:
                alpha, beta = profile(start_time + k * step + half, x, y,
                                      start_distance + k * travel + half_travel)
                asked = True
            else:
                asked = (start_time + k * step + half if by_time
                         else start_distance + k * travel + half_travel) >= until
                if asked:
                    alpha, beta, by, until = held(start_time + k * step + half,
                                                  start_distance + k * travel + half_travel)
                    by_time = by == 'time'
            if asked:
                alpha, beta = float(alpha), float(beta)
                k1t = None
            end = gamma + step * clipped
            if (clipped > 0.0 and gamma <= gamma_max < end) or (
                    clipped < 0.0 and end < gamma_min <= gamma):
                x, y, theta, gamma, u_step = _rk4(x, y, theta, gamma, v, u, alpha, beta, step,
                                                  params)
                applied += u_step
                k1t = None
                continue
            low, high = (gamma_min - gamma) / step, (gamma_max - gamma) / step
            steady = low <= clipped <= high
            if steady:
                u_step = clipped  # what saturate_rate's min and max below return then
            else:
                u_step = min(max(clipped, min(low, 0.0)), max(high, 0.0))
                k1t = None
            x, y, theta, k4t = _rk4_pose(x, y, theta, gamma, v, u_step, alpha, beta, step,
                                         params, k1t)
            gamma = gamma + step * u_step
            applied += u_step
            k1t = k4t if steady else None
        self._x, self._y, self._theta, self._gamma = x, y, theta, gamma
        self.time = start_time + steps * step
        self.distance = start_distance + steps * travel
        self.gamma_rate = u_step
        self._update_slip()
        return applied / steps

    def _advance_actuated(self, u, duration):
        """
        :meth:`advance` through the actuator: dead time, lag, then the rate and angle limits.

        The command is sent at :attr:`time`; the valve commands over the interval come from
        the actuator's buffer (split where they change), each piece in equal RK4 steps of at
        most ``dt``. Each step is driven by the lag's exact mean rate over it
        (:func:`lhd_smpc.actuator.lag_response`), which :func:`_rk4` saturates at the bounds.
        """
        actuator = self.actuator
        actuator.command(self.time, u)
        if duration == 0.0:
            return 0.0
        x, y, theta, gamma = self._x, self._y, self._theta, self._gamma
        v, params, profile = self._speed, self.params, self._slip
        elapsed, applied, u_step = 0.0, 0.0, 0.0
        start_time, start_distance, speed = self.time, self.distance, abs(v)
        for piece, command in actuator.segments(start_time, duration):
            steps = max(1, math.ceil(piece / self.dt - 1e-9))
            step = piece / steps
            for _ in range(steps):
                middle = elapsed + 0.5 * step
                alpha, beta = profile(start_time + middle, x, y,
                                      start_distance + speed * middle)
                mean = actuator.step(command, step)
                x, y, theta, gamma, u_step = _rk4(x, y, theta, gamma, v, mean, float(alpha),
                                                  float(beta), step, params)
                applied += u_step * step
                elapsed += step
        self._x, self._y, self._theta, self._gamma = x, y, theta, gamma
        self.time = start_time + duration
        self.distance = start_distance + speed * duration
        # The rate the hinge turns at now: the lag's, or zero against a bound.
        rate = actuator.rate
        blocked = (rate > 0.0 and gamma >= params.gamma_max) or (
            rate < 0.0 and gamma <= params.gamma_min)
        self.gamma_rate = 0.0 if blocked else rate
        self._update_slip()
        return applied / duration

    def yaw_rate(self):
        """Yaw rate now [rad/s]: eq. 14 with the current slip and the last applied rate."""
        return float(yaw_rate(self._gamma, self._speed, self.gamma_rate, self.alpha, self.beta,
                              self.params))

    def rear_pose(self):
        """Rear axle pose ``(x_r, y_r, theta_r)`` now (eqs. 3, 4)."""
        x_r, y_r, theta_r = rear_pose(self.state, self.params)
        return float(x_r), float(y_r), float(theta_r)
