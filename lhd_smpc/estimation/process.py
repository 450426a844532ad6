"""
The process model of the slip EKF: the slip kinematics, their discrete map and its Jacobian.

State ``s = [x_f, y_f, theta_f, gamma, alpha, beta]``: the front axle pose and the articulation
angle of :mod:`lhd_smpc.vehicle`, and the rear (``alpha``) and front (``beta``) slip angles.
Process: the simulator's slip kinematics (Nayl et al., MED 2012, eqs. 9, 10, 14, ``dgamma/dt =
u``) with the known inputs ``v`` (wheel speed) and ``u = dgamma/dt`` (articulation rate), and slip
as a random walk. Measurement ``z = H s = [x_f, y_f, theta_f, gamma]``.

The yaw rate of eq. 14 and its partial derivatives are :func:`lhd_smpc.vehicle.yaw_rate` and
:func:`yaw_rate_gradient`; everything here is built on those two.
"""

import functools
import math

from lhd_smpc.vehicle import state_derivative, yaw_rate_parts
import numpy as np

STATE_SIZE = 6
MEASUREMENT_SIZE = 4
X, Y, THETA, GAMMA, ALPHA, BETA = range(STATE_SIZE)
POSE = slice(0, 4)
SLIP = slice(4, 6)
PLANAR = [X, Y, THETA]  # the planar pose of the front body

# The measurement picks the first four states: z = H s.
H = np.hstack((np.eye(MEASUREMENT_SIZE), np.zeros((MEASUREMENT_SIZE, 2))))
H.setflags(write=False)
IDENTITY = np.eye(STATE_SIZE)
IDENTITY.setflags(write=False)
_TWO_PI = 2.0 * math.pi


def _angle_trig(gamma, alpha, beta):
    """
    Return the cosines and the sines of ``gamma - alpha``, ``alpha``, ``gamma + beta - alpha``.

    With ``math`` on Python floats; otherwise (numpy scalars, arrays, floats mixed with arrays)
    the three angles stacked in the shape all three broadcast to, two numpy calls.
    """
    if type(gamma) is float and type(alpha) is float and type(beta) is float:
        hinge, turn = gamma - alpha, gamma + beta - alpha
        return ((math.cos(hinge), math.cos(alpha), math.cos(turn)),
                (math.sin(hinge), math.sin(alpha), math.sin(turn)))
    turn = gamma + beta - alpha
    angles = np.empty((3,) + np.shape(turn))
    angles[0] = gamma - alpha
    angles[1] = alpha
    angles[2] = turn
    return np.cos(angles), np.sin(angles)


def yaw_rate_gradient(gamma, speed, gamma_rate, alpha, beta, params, scale=1.0):
    """
    Return eq. 14's yaw rate ``omega`` and its partial derivatives by ``gamma, alpha, beta``.

    With ``D = l_f cos(gamma - alpha) + l_r cos(alpha)`` (:func:`~lhd_smpc.vehicle.
    hinge_denominator`) and ``N = v sin(gamma + beta - alpha) + l_r u cos(alpha)``, ``omega = N /
    D`` (:func:`~lhd_smpc.vehicle.yaw_rate`, here from the sines and cosines computed once:
    :func:`~lhd_smpc.vehicle.yaw_rate_parts`) and ``d omega / dq = (dN/dq - omega dD/dq) / D``:
    ``dD/dgamma = -l_f sin(gamma - alpha)``, ``dD/dalpha = l_f sin(gamma - alpha) - l_r
    sin(alpha)``, ``dN/dgamma = dN/dbeta = -dN/dalpha - l_r u sin(alpha) = v cos(gamma + beta -
    alpha)``. Python floats or broadcastable arrays.

    :param scale: a factor on all four (the Runge-Kutta step of :func:`transition_batch`)
    :return: ``scale`` times ``(omega, d omega/d gamma, d omega/d alpha, d omega/d beta)``
    """
    (cos_hinge, cos_alpha, cos_turn), (sin_hinge, sin_alpha, sin_turn) = _angle_trig(
        gamma, alpha, beta)
    numerator, denominator = yaw_rate_parts(sin_turn, cos_hinge, cos_alpha, speed, gamma_rate,
                                            params)
    omega = numerator / denominator
    inverse = scale / denominator
    v_cos_turn = speed * cos_turn
    omega_gamma = (v_cos_turn + omega * (params.l_f * sin_hinge)) * inverse
    # d omega / d alpha = -(v cos(gamma + beta - alpha) + omega l_f sin(gamma - alpha)) / D
    #                     - l_r sin(alpha) (u - omega) / D, its first term -d omega / d gamma
    omega_alpha = params.l_r * sin_alpha * (omega - gamma_rate) * inverse - omega_gamma
    return (omega if scale == 1.0 else scale * omega, omega_gamma, omega_alpha,
            v_cos_turn * inverse)


def derivative_and_jacobian(state, speed, gamma_rate, params):
    """
    Process model ``ds/dt = f(s, v, u)`` and its Jacobian ``A = df/ds`` (analytic).

    ``dx/dt = v cos(theta + beta)``, ``dy/dt = v sin(theta + beta)`` (eqs. 9, 10), ``dtheta/dt``
    the yaw rate of eq. 14, ``dgamma/dt = u`` (the simulator's
    :func:`~lhd_smpc.vehicle.state_derivative`), ``dalpha/dt = dbeta/dt = 0``; the yaw rate's
    derivatives from :func:`yaw_rate_gradient`.

    :param state: ``[x_f, y_f, theta_f, gamma, alpha, beta]``
    :return: ``(f (6,), A (6, 6))``
    """
    _, _, theta, gamma, alpha, beta = (float(value) for value in state)
    speed, gamma_rate = float(speed), float(gamma_rate)
    course = theta + beta
    cos_course, sin_course = math.cos(course), math.sin(course)
    _, omega_g, omega_a, omega_b = yaw_rate_gradient(gamma, speed, gamma_rate, alpha, beta,
                                                     params)
    derivative = np.zeros(STATE_SIZE)
    derivative[POSE] = state_derivative((0.0, 0.0, theta, gamma), speed, gamma_rate, alpha, beta,
                                        params)
    jacobian = np.zeros((STATE_SIZE, STATE_SIZE))
    jacobian[X, THETA] = jacobian[X, BETA] = -speed * sin_course
    jacobian[Y, THETA] = jacobian[Y, BETA] = speed * cos_course
    jacobian[THETA, GAMMA:] = omega_g, omega_a, omega_b
    return derivative, jacobian


@functools.lru_cache(maxsize=64)
def _substeps(duration, max_substep):
    """Return ``(count, length)`` of the equal Runge-Kutta steps over ``duration``."""
    steps = max(1, math.ceil(duration / max_substep - 1e-9))
    return steps, duration / steps


def transition(state, duration, speed, gamma_rate, params, max_substep=0.1):
    """
    Propagate the state over ``duration`` with the inputs held; return it and its Jacobian.

    :func:`transition_batch` on one state.

    :param duration: [s], >= 0
    :param max_substep: longest Runge-Kutta step [s]
    :return: ``(next_state (6,), F (6, 6))``
    """
    states, jacobians = transition_batch(np.asarray(state, dtype=float).reshape(1, STATE_SIZE),
                                         duration, speed, gamma_rate, params, max_substep)
    return states[0], jacobians[0]


@functools.lru_cache(maxsize=16)
def _stage_maps(steps):
    """
    Return the constant maps of :func:`transition_batch` for ``steps`` Runge-Kutta steps.

    - ``stages`` (M, 4 S + 1), ``M = 2 S + 1``: from the rates ``r_j`` at ``gamma_0 + u h j /
      2`` (times ``h``) to the heading (or a sensitivity) at stage ``k`` of step ``i`` (column
      ``4 i + k``) relative to its initial value, and after the ``S`` steps (last column): step
      ``i`` adds ``(r_2i + 4 r_2i+1 + r_2i+2) / 6``, its stages sit at ``0``, ``r_2i / 2``,
      ``r_2i+1 / 2`` and ``r_2i+1`` beyond its start;
    - ``weights`` (4 S,): the Runge-Kutta weights ``(1, 2, 2, 1) / 6`` of the stages;
    - ``travel`` (M,): ``j / 2`` (times ``h u`` the articulation travelled).
    """
    points = 2 * steps + 1
    stages = np.zeros((points, 4 * steps + 1))
    simpson = np.zeros(points)
    for i in range(steps):
        stages[:, 4 * i:4 * i + 4] += simpson[:, None]
        stages[2 * i, 4 * i + 1] += 0.5
        stages[2 * i + 1, 4 * i + 2] += 0.5
        stages[2 * i + 1, 4 * i + 3] += 1.0
        simpson[2 * i:2 * i + 3] += (1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0)
    stages[:, -1] = simpson
    weights = np.tile((1.0 / 6.0, 2.0 / 6.0, 2.0 / 6.0, 1.0 / 6.0), steps)
    travel = 0.5 * np.arange(points)
    for array in (stages, weights, travel):
        array.setflags(write=False)
    return stages, weights, travel


def transition_batch(states, duration, speed, gamma_rate, params, max_substep=0.1):
    """
    Propagate many states with the same inputs at once; return them and their Jacobians.

    Classical Runge-Kutta on each state together with its sensitivity ``dF/dt = A F``
    (:func:`derivative_and_jacobian`); the returned ``F`` is then the exact Jacobian of the
    returned discrete map (Runge-Kutta methods commute with linearisation), so the covariance
    propagates with the map the state uses.

    Written out for this model: the yaw rate of eq. 14 depends on neither the position nor the
    heading, and ``gamma(t) = gamma_0 + u t``, so within a step its four stages need the yaw rate
    (and its derivatives by ``gamma``, ``alpha``, ``beta``: :func:`yaw_rate_gradient`) at three
    instants only, the start, middle and end, the middle one shared by stages 2 and 3 and the end
    one by the next step's first stage; the heading, its sensitivities and then the position
    follow as sums over the stages. Vectorised over the rows, the steps and the stages: the
    rates at the half steps in one call, the stage headings and sensitivities by a constant
    product (:func:`_stage_maps`), the position and its sensitivities by one more. Headings are
    not wrapped.

    :param states: ``(N, 6)``
    :param duration: [s], >= 0
    :param max_substep: longest Runge-Kutta step [s]
    :return: ``(next_states (N, 6), F (N, 6, 6))``
    """
    states = np.asarray(states, dtype=float)
    count = states.shape[0]
    jacobians = np.empty((count, STATE_SIZE, STATE_SIZE))
    jacobians[:] = IDENTITY
    if not duration > 0.0:
        return states.copy(), jacobians
    steps, h = _substeps(duration, max_substep)
    stage_map, weights, travel = _stage_maps(steps)
    v, u = float(speed), float(gamma_rate)
    alpha, beta = states[:, ALPHA:ALPHA + 1], states[:, BETA:]
    # h times the yaw rate and its derivatives by gamma, alpha, beta at the half steps:
    # rates (N, 4, M).
    articulation = states[:, GAMMA:GAMMA + 1] + (h * u) * travel
    rates = np.empty((count, 4, travel.size))
    for index, rate in enumerate(yaw_rate_gradient(articulation, v, u, alpha, beta, params, h)):
        rates[:, index] = rate
    # Stage headings and sensitivities relative to the start (N, 4, 4 S) and at the end.
    staged = rates @ stage_map
    course = staged[:, 0, :-1] + (states[:, THETA:THETA + 1] + beta)
    trig = np.empty((count, 2, 4 * steps))
    np.cos(course, out=trig[:, 0])
    np.sin(course, out=trig[:, 1])
    predicted = states.copy()
    predicted[:, THETA] += staged[:, 0, -1]
    predicted[:, GAMMA] += steps * (h * u)
    # The stage values [1, theta_g, theta_a, theta_b + 1] times the weights w v h.
    sensitivities = staged[:, :, :-1]
    sensitivities[:, 0] = 1.0
    sensitivities[:, 3] += 1.0
    sensitivities *= (v * h) * weights
    # sums[:, 0 or 1] = sum over the stages of w v h cos or sin(course) times [1, theta_g,
    # theta_a, theta_b + 1].
    sums = trig @ sensitivities.transpose(0, 2, 1)
    predicted[:, X:THETA] += sums[:, :, 0]
    np.negative(sums[:, 1], out=jacobians[:, X, THETA:])
    jacobians[:, Y, THETA:] = sums[:, 0]
    jacobians[:, THETA, GAMMA:] = staged[:, 1:, -1]
    return predicted, jacobians


def discrete_process_noise(density, jac, duration):
    """Trapezoidal ``Q_d = (F Q_c F' + Q_c) dt / 2`` of a continuous density ``Q_c``."""
    return 0.5 * duration * (jac @ density @ jac.T + density)


def wrap(angle):
    """Wrap a Python float angle to (-pi, pi]."""
    wrapped = math.remainder(angle, _TWO_PI)
    return math.pi if wrapped == -math.pi else wrapped


def wrap_array(angles):
    """Wrap an array of angles to (-pi, pi]: the remainder by -2 pi lies in (-2 pi, 0]."""
    return np.remainder(angles - math.pi, -_TWO_PI) + math.pi


def residual(z, predicted):
    """Innovation ``z - h(s)`` with the heading difference wrapped to (-pi, pi]."""
    difference = np.asarray(z, dtype=float) - np.asarray(predicted, dtype=float)
    difference[THETA] = wrap(float(difference[THETA]))
    return difference


def tie_rows(states, covariances, rows):
    """
    Keep ``alpha = beta`` and their covariance rows equal in the selected rows (in place).

    The tied slip model (``EkfSettings.slip_model``), the paper's ``alpha = beta``.

    :param states: ``(K, 6)``
    :param covariances: ``(K, 6, 6)``
    :param rows: ``(K,)`` booleans
    """
    for index in np.flatnonzero(rows):
        state, covariance = states[index], covariances[index]
        mean = 0.5 * (state[ALPHA] + state[BETA])
        state[ALPHA] = state[BETA] = mean
        row = 0.5 * (covariance[ALPHA, :] + covariance[BETA, :])
        variance = 0.5 * (row[ALPHA] + row[BETA])
        row[ALPHA] = row[BETA] = variance
        covariance[ALPHA, :] = covariance[BETA, :] = row
        covariance[:, ALPHA] = covariance[:, BETA] = row
