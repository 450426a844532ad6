"""
Linear error models of the MPC, their exact discretisation and condensed prediction.

The state is ``x = [e_d, e_h, e_c, gamma]``: the lateral error [m], the heading error [rad],
the curvature error [1/m] (Nayl et al., MED 2012, §II.C) and the articulation angle [rad],
appended so that the MPC can bound it. The input is ``u = dgamma/dt`` [rad/s].

Two models, one per mode ``i`` with nominal slip ``(alpha_i, beta_i)``:

- ``paper``: eqs. 20-21 exactly as printed, ``A = [[0, v, 0], [0, 0, v], [0, 0, 0]]``,
  ``B_i = [0, l_f (1 + beta_i - 2 alpha_i) / (l_f + l_r)^2,
  (l_r + l_f (1 + alpha_i^2 - alpha_i beta_i)) / (l_f + l_r)^2]``, with ``gamma`` appended
  (``dgamma/dt = u``). It has no affine term and no curvature preview: the slip acts only
  through ``B_i``: with ``alpha = beta``, ``B_3`` does not change and ``B_2`` changes by 9 %
  over the slip range (0 to 0.09 rad), the correctly linearised ``B`` by at most 0.41 %.
  ``B_2`` carries units of 1/m where the yaw rate per articulation rate is dimensionless.
- ``slip_aware`` (the default): the linearised exact error dynamics (doc/models.md,
  "The slip-aware prediction model"). With ``D = l_f cos(gamma - alpha) + l_r cos(alpha)``,
  ``g = l_r cos(alpha) / D`` (eq. 14) and
  ``k = d kappa_ss / d gamma``, both at the steady articulation ``gamma*`` of the mode's nominal
  slip: ``de_d/dt = v e_h (+ v beta_hat)``, ``de_h/dt = -v kappa_l^2 e_d + v e_c + g u``,
  ``de_c/dt = k u``, ``dgamma/dt = u``. The drift ``v beta_hat`` appears when ``e_h`` is the body
  heading error (``error_definition='paper'``); with the course error (``'slip_aware'``,
  ``e_h = theta_f + beta_hat - theta_p``) it is inside ``e_h``. The curvature preview
  ``kappa_p,k`` enters as the exact jump ``-(kappa_p,k+1 - kappa_p,k)`` of ``e_c`` between
  prediction intervals and as the input set-point ``(gamma*_k+1 - gamma*_k) / T_s`` with
  ``gamma*_k`` the steady articulation of ``kappa_p,k`` at the estimated slip, which carries the
  curvature shift ``~(beta_hat - alpha_hat) / (l_f + l_r)``. At constant slip on a circle the
  equilibrium ``x = 0, u = 0`` of this model is the true one: it is offset-free.

With an actuator lag ``tau > 0`` (:mod:`lhd_smpc.actuator`) the state gains the rate the hinge
actually turns at, ``x = [e_d, e_h, e_c, gamma, r]``, and the input is the commanded rate:
wherever ``u`` acted it is ``r`` now, and ``dr/dt = (u - r) / tau`` (:func:`lag_matrices`).

Discretisation is the exact zero-order hold (``A`` is nilpotent for ``kappa_l = 0`` without a
lag, so the series ends; otherwise a scaled and squared Taylor series to machine precision).
"""

from dataclasses import dataclass
import math

from lhd_smpc import vehicle
import numpy as np

MODELS = ('paper', 'slip_aware')
ERROR_DEFINITIONS = ('paper', 'slip_aware')
STATE_SIZE = 4
OUTPUT_SIZE = 3
E_D, E_H, E_C, GAMMA = range(STATE_SIZE)
#: Index of the actual articulation rate in the state of a model with an actuator lag.
RATE = STATE_SIZE


def paper_matrices(speed, alpha, beta, params):
    """
    Return ``(A, B)`` of eqs. 20-21 exactly as printed, with ``gamma`` appended.

    :param speed: front speed ``v`` [m/s]
    :param alpha: nominal rear slip ``alpha_i`` [rad]
    :param beta: nominal front slip ``beta_i`` [rad]
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    :return: ``A`` (4, 4), ``B`` (4,)
    """
    l_f, l_r = params.l_f, params.l_r
    square = (l_f + l_r) ** 2
    a = np.zeros((STATE_SIZE, STATE_SIZE))
    a[E_D, E_H] = speed
    a[E_H, E_C] = speed
    b = np.array([0.0,
                  l_f * (1.0 + beta - 2.0 * alpha) / square,
                  (l_r + l_f * (1.0 + alpha ** 2 - alpha * beta)) / square,
                  1.0])
    return a, b


def slip_aware_matrices(speed, alpha, beta, params, curvature=0.0):
    """
    Return ``(A, B)`` of the slip-aware error model, linearised at the steady articulation.

    ``gamma*`` solves ``kappa_ss(gamma*, alpha, beta) = curvature``; ``B = [0, g, k, 1]`` with
    ``g = l_r cos(alpha) / D`` (eq. 14) and ``k = d kappa_ss / d gamma`` at ``gamma*``;
    ``A[e_h, e_d] = -v curvature^2`` (the progress term, zero on a straight line).

    :param curvature: path curvature of the linearisation point ``kappa_l`` [1/m]
    :return: ``A`` (4, 4), ``B`` (4,)
    """
    gamma_star = float(vehicle.steady_articulation(curvature, alpha, beta, params))
    a = np.zeros((STATE_SIZE, STATE_SIZE))
    a[E_D, E_H] = speed
    a[E_H, E_D] = -speed * curvature ** 2
    a[E_H, E_C] = speed
    b = np.array([0.0,
                  float(vehicle.articulation_gain(gamma_star, alpha, params)),
                  float(vehicle.curvature_sensitivity(gamma_star, alpha, beta, params)),
                  1.0])
    return a, b


def lag_matrices(a, b, time_constant):
    """
    Return ``(A, B)`` with the actuator lag as a state: ``x = [..., r]``, input ``u_cmd``.

    ``dx/dt = A x + B r`` and ``dr/dt = (u_cmd - r) / tau`` (:mod:`lhd_smpc.actuator`):
    ``A_lag = [[A, B], [0, -1/tau]]``, ``B_lag = [0, ..., 1/tau]``. ``tau = 0``: ``(A, B)``.
    """
    if time_constant == 0.0:
        return a, b
    n = a.shape[0]
    lagged = np.zeros((n + 1, n + 1))
    lagged[:n, :n] = a
    lagged[:n, n] = b
    lagged[n, n] = -1.0 / time_constant
    command = np.zeros(n + 1)
    command[n] = 1.0 / time_constant
    return lagged, command


def expm(matrix):
    """
    Return the matrix exponential of a small square matrix.

    Scaling and squaring with a Taylor series summed until its terms vanish in double
    precision; exact for the nilpotent matrices of the paper model.
    """
    matrix = np.asarray(matrix, dtype=float)
    norm = np.abs(matrix).sum(axis=1).max() if matrix.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    scaled = matrix / 2.0 ** squarings
    result = np.eye(matrix.shape[0])
    term = np.eye(matrix.shape[0])
    for order in range(1, 30):
        term = term @ scaled / order
        result = result + term
        if not np.any(term):
            break
        if np.abs(term).max() < 1e-18 * max(1.0, np.abs(result).max()):
            break
    for _ in range(squarings):
        result = result @ result
    return result


def discretize(a, b, period):
    """
    Exact zero-order-hold discretisation of ``dx/dt = A x + B u + c``.

    The exponential of ``[[A, B, I], [0, 0, 0]] T`` gives ``A_d = e^(A T)``,
    ``B_d = int_0^T e^(A s) ds B`` and ``E_d = int_0^T e^(A s) ds`` (the map of a constant affine
    term ``c``), so ``x_k+1 = A_d x_k + B_d u_k + E_d c``.

    :param a: (n, n)
    :param b: (n,)
    :param period: ``T_s`` [s], > 0
    :return: ``(A_d (n, n), B_d (n,), E_d (n, n))``
    :raises ValueError: ``period`` not positive
    """
    if not period > 0.0:
        raise ValueError(f'period: must be > 0, got {period!r}')
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    block = np.zeros((2 * n + 1, 2 * n + 1))
    block[:n, :n] = a
    block[:n, n] = np.asarray(b, dtype=float)
    block[:n, n + 1:] = np.eye(n)
    exponential = expm(block * period)
    return exponential[:n, :n], exponential[:n, n].copy(), exponential[:n, n + 1:]


def input_map(prediction_horizon, control_horizon):
    """
    Return the (N_p, N_c) matrix that maps ``u_0..u_{Nc-1}`` to ``u_0..u_{Np-1}``.

    The last move is held after the control horizon.
    """
    rows = np.minimum(np.arange(prediction_horizon), control_horizon - 1)
    mapping = np.zeros((prediction_horizon, control_horizon))
    mapping[np.arange(prediction_horizon), rows] = 1.0
    return mapping


@dataclass(frozen=True)
class Condensed:
    """
    Condensed prediction ``X = Phi x_0 + Gamma U + Lambda C`` over the horizon.

    ``X`` stacks ``x_1..x_Np`` (each of size 4), ``U`` is ``u_0..u_{Nc-1}`` (held after ``N_c``)
    and ``C`` stacks the per-step affine terms ``c_0..c_{Np-1}`` of
    ``x_k+1 = A_d x_k + B_d u_k + c_k``.
    """

    phi: np.ndarray
    gamma: np.ndarray
    lam: np.ndarray

    def predict(self, x0, inputs, affine=None):
        """Return the states ``x_1..x_Np`` as an (N_p, n) array."""
        stacked = self.phi @ np.asarray(x0, dtype=float) + self.gamma @ np.asarray(inputs)
        if affine is not None:
            stacked = stacked + self.lam @ np.asarray(affine, dtype=float).ravel()
        return stacked.reshape(-1, self.phi.shape[1])


def condense(a_d, b_d, prediction_horizon, control_horizon):
    """
    Build the condensed prediction matrices of the discrete model.

    :return: :class:`Condensed` with ``Phi`` (4 N_p, 4), ``Gamma`` (4 N_p, N_c) and
        ``Lambda`` (4 N_p, 4 N_p)
    :raises ValueError: a horizon below 1 or ``N_c > N_p``
    """
    if prediction_horizon < 1 or control_horizon < 1:
        raise ValueError('prediction_horizon, control_horizon: must be >= 1')
    if control_horizon > prediction_horizon:
        raise ValueError(f'control_horizon: must be <= prediction_horizon, got '
                         f'{control_horizon} > {prediction_horizon}')
    n = a_d.shape[0]
    powers = [np.eye(n)]
    for _ in range(prediction_horizon):
        powers.append(powers[-1] @ a_d)
    phi = np.vstack(powers[1:])
    lam = np.zeros((n * prediction_horizon, n * prediction_horizon))
    per_input = np.zeros((n * prediction_horizon, prediction_horizon))
    for k in range(prediction_horizon):
        for j in range(k + 1):
            lam[n * k:n * (k + 1), n * j:n * (j + 1)] = powers[k - j]
            per_input[n * k:n * (k + 1), j] = powers[k - j] @ b_d
    gamma = per_input @ input_map(prediction_horizon, control_horizon)
    return Condensed(phi, gamma, lam)


def simulate(a_d, b_d, x0, inputs, affine=None):
    """
    Step the discrete model ``x_k+1 = A_d x_k + B_d u_k + c_k`` one step at a time.

    :param inputs: ``u_0..u_{n-1}``
    :param affine: ``c_0..c_{n-1}`` as an (n, 4) array, or ``None``
    :return: ``x_1..x_n`` as an (n, 4) array
    """
    x = np.asarray(x0, dtype=float)
    states = []
    for k, u in enumerate(np.asarray(inputs, dtype=float)):
        x = a_d @ x + b_d * u
        if affine is not None:
            x = x + affine[k]
        states.append(x)
    return np.array(states)


class ErrorModel:
    """
    One mode's discrete error model, its condensed prediction and its per-step terms.

    :param model: ``'paper'`` (eqs. 20-21) or ``'slip_aware'``
    :param speed: front speed the matrices are built for [m/s]
    :param alpha: nominal rear slip of the mode [rad]
    :param beta: nominal front slip of the mode [rad]
    :param period: ``T_s`` [s]
    :param prediction_horizon: ``N_p``
    :param control_horizon: ``N_c``
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    :param error_definition: which heading error the inputs carry: ``'paper'`` (body,
        ``theta_f - theta_p``) or ``'slip_aware'`` (course, ``theta_f + beta_hat - theta_p``)
    :param linearization_curvature: ``kappa_l`` of the slip-aware model [1/m]
    :param actuator_time_constant: ``tau`` of the actuator lag [s]; > 0 appends the actual
        rate ``r`` to the state (:func:`lag_matrices`)
    :raises ValueError: naming the bad argument
    """

    def __init__(self, model, speed, alpha, beta, period, prediction_horizon, control_horizon,
                 params, error_definition='slip_aware', linearization_curvature=0.0,
                 actuator_time_constant=0.0):
        if model not in MODELS:
            raise ValueError(f'model: expected one of {MODELS}, got {model!r}')
        if error_definition not in ERROR_DEFINITIONS:
            raise ValueError(f'error_definition: expected one of {ERROR_DEFINITIONS}, got '
                             f'{error_definition!r}')
        for name, value in (('speed', speed), ('alpha', alpha), ('beta', beta),
                            ('linearization_curvature', linearization_curvature)):
            if not math.isfinite(value):
                raise ValueError(f'{name}: must be finite, got {value!r}')
        self.model = model
        self.error_definition = error_definition
        self.speed = float(speed)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.period = float(period)
        self.prediction_horizon = int(prediction_horizon)
        self.control_horizon = int(control_horizon)
        self.params = params
        if model == 'paper':
            self.a, self.b = paper_matrices(self.speed, self.alpha, self.beta, params)
        else:
            self.a, self.b = slip_aware_matrices(self.speed, self.alpha, self.beta, params,
                                                 linearization_curvature)
        if not (math.isfinite(actuator_time_constant) and actuator_time_constant >= 0.0):
            raise ValueError(f'actuator_time_constant: must be >= 0, got '
                             f'{actuator_time_constant!r}')
        self.time_constant = float(actuator_time_constant)
        self.a, self.b = lag_matrices(self.a, self.b, self.time_constant)
        self.state_size = self.a.shape[0]
        self.a_d, self.b_d, self.e_d = discretize(self.a, self.b, self.period)
        self.condensed = condense(self.a_d, self.b_d, self.prediction_horizon,
                                  self.control_horizon)

    def initial_state(self, errors, gamma, rate=0.0):
        """Return ``x_0 = [e_d, e_h, e_c, gamma]`` (``[..., gamma, rate]`` with a lag)."""
        if self.state_size == STATE_SIZE:
            return np.array([errors[0], errors[1], errors[2], gamma], dtype=float)
        return np.array([errors[0], errors[1], errors[2], gamma, rate], dtype=float)

    def propagate(self, x0, segments, speed, beta_hat, curvature_preview=None):
        """
        Predict the state through the commands already sent, exactly (zero-order hold).

        :param x0: the state at the measurement's stamp
        :param segments: ``[(duration [s], command [rad/s]), ...]`` in order
            (:meth:`lhd_smpc.actuator.CommandBuffer.segments`)
        :param speed: front speed [m/s]
        :param beta_hat: estimated front slip [rad]: the drift ``v beta_hat`` of ``e_d`` when
            the heading error is the body's (``error_definition='paper'``, slip-aware model)
        :param curvature_preview: the path curvature of the intervals of ``T_s`` from the
            stamp (slip-aware model): ``e_c`` jumps by ``-(kappa_k+1 - kappa_k)`` at the end of
            interval ``k``, as in :meth:`affine_terms`
        :return: the state at the end of the last segment
        """
        x = np.asarray(x0, dtype=float)
        drift = self.model == 'slip_aware' and self.error_definition == 'paper' and beta_hat
        preview = None
        if self.model == 'slip_aware' and curvature_preview is not None:
            preview = np.asarray(curvature_preview, dtype=float).ravel()
        elapsed, boundary = 0.0, 1
        pieces = list(segments)
        while pieces:
            duration, command = pieces.pop(0)
            cut = boundary * self.period - elapsed
            if preview is not None and boundary < preview.size and cut < duration - 1e-12:
                pieces.insert(0, (duration - cut, command))
                duration = cut
            if duration > 0.0:
                a_d, b_d, e_d = discretize(self.a, self.b, duration)
                x = a_d @ x + b_d * command
                if drift:
                    x = x + e_d[:, E_D] * (speed * beta_hat)
            elapsed += duration
            if preview is not None and boundary < preview.size and \
                    elapsed >= boundary * self.period - 1e-12:
                x[E_C] -= preview[boundary] - preview[boundary - 1]
                boundary += 1
        return x

    def affine_terms(self, curvature_preview, alpha_hat, beta_hat, speed, none_if_zero=False):
        """
        Return the per-step affine terms ``c_0..c_{Np-1}`` (N_p, 4).

        Zero for the paper model. Slip-aware: ``E_d [v beta_hat, 0, 0, 0]`` (body heading error
        only) plus the jump ``-(kappa_k+1 - kappa_k)`` of ``e_c`` at the end of step ``k``.

        :param none_if_zero: return ``None`` instead of zeros (the fast path of the MPC)
        """
        drift = self.model == 'slip_aware' and self.error_definition == 'paper' and beta_hat
        curvature = np.asarray(curvature_preview, dtype=float)
        varies = self.model == 'slip_aware' and curvature.size > 1 and \
            not (curvature == curvature[0]).all()
        if none_if_zero and not (drift or varies):
            return None
        terms = np.zeros((self.prediction_horizon, self.state_size))
        if drift:
            terms += self.e_d[:, E_D] * (speed * beta_hat)
        if varies:
            terms[:-1, E_C] -= curvature[1:] - curvature[:-1]
        return terms

    def step_terms(self, curvature_preview, alpha_hat, beta_hat, speed):
        """
        Return ``(affine, reference, setpoint)`` of one step, each ``None`` where it is zero.

        The same as :meth:`affine_terms`, :meth:`reference` and :meth:`input_setpoint` with
        ``none_if_zero=True`` (the MPC's step), with their common checks made once.
        """
        curvature = np.asarray(curvature_preview, dtype=float)
        slip_aware = self.model == 'slip_aware'
        drift = slip_aware and self.error_definition == 'paper' and beta_hat
        # Not every value equal to the first (on Python floats: faster for a few values).
        values = curvature.ravel().tolist()
        varies = slip_aware and len(values) > 1 and values.count(values[0]) < len(values)
        affine = reference = setpoint = None
        if drift or varies:
            affine = np.zeros((self.prediction_horizon, self.state_size))
            if drift:
                affine += self.e_d[:, E_D] * (speed * beta_hat)
                reference = np.array([0.0, -beta_hat, 0.0])
            if varies:
                affine[:-1, E_C] -= curvature[1:] - curvature[:-1]
                setpoint = np.zeros(self.prediction_horizon)
                gamma_star = vehicle.steady_articulation_closed_form(curvature, alpha_hat,
                                                                     beta_hat, self.params)
                rates = setpoint[:-1]
                np.subtract(gamma_star[1:], gamma_star[:-1], out=rates)
                rates /= self.period
        return affine, reference, setpoint

    def reference(self, beta_hat, none_if_zero=False):
        """
        Return the output set-point ``r`` of ``[e_d, e_h, e_c]`` (eq. 22).

        Zero, except for the slip-aware model on the body heading error: there the tangent
        course is ``e_h = -beta_hat``.

        :param none_if_zero: return ``None`` instead of zeros
        """
        if self.model == 'slip_aware' and self.error_definition == 'paper' and beta_hat:
            return np.array([0.0, -beta_hat, 0.0])
        return None if none_if_zero else np.zeros(OUTPUT_SIZE)

    def input_setpoint(self, curvature_preview, alpha_hat, beta_hat, none_if_zero=False):
        """
        Return the input set-point ``s_0..s_{Np-1}`` of eq. 22 [rad/s].

        Zero for the paper model. Slip-aware: ``(gamma*_k+1 - gamma*_k) / T_s``, the articulation
        rate that follows the previewed curvature at the estimated slip; zero on the last step.

        :param none_if_zero: return ``None`` instead of zeros
        """
        curvature = np.asarray(curvature_preview, dtype=float)
        if self.model == 'paper' or curvature.size < 2 or (curvature == curvature[0]).all():
            return None if none_if_zero else np.zeros(self.prediction_horizon)
        setpoint = np.zeros(self.prediction_horizon)
        gamma_star = vehicle.steady_articulation_closed_form(curvature, alpha_hat, beta_hat,
                                                             self.params)
        setpoint[:-1] = (gamma_star[1:] - gamma_star[:-1]) / self.period
        return setpoint


def predicted_poses(reference_xy, reference_yaw, predicted_errors, beta_hat=0.0,
                    error_definition='slip_aware'):
    """
    Turn predicted errors along the reference preview into front-axle poses.

    Pose ``k`` is the reference point ``k`` moved by ``e_d,k`` along its left normal, with the
    body heading ``theta_p + e_h`` (``- beta_hat`` when ``e_h`` is the course error).

    :param reference_xy: (K, 2) reference points, ``k = 0`` the closest point
    :param reference_yaw: (K,) reference headings [rad]
    :param predicted_errors: (K, 3) ``[e_d, e_h, e_c]`` at those points
    :return: ``(xy (K, 2), yaw (K,))``
    :raises ValueError: shapes that do not agree
    """
    xy = np.asarray(reference_xy, dtype=float)
    yaw = np.asarray(reference_yaw, dtype=float)
    errors = np.asarray(predicted_errors, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (xy.shape[0],) \
            or errors.shape[0] != xy.shape[0] or errors.ndim != 2 or errors.shape[1] < 2:
        raise ValueError(f'reference_xy, reference_yaw, predicted_errors: shapes {xy.shape}, '
                         f'{yaw.shape}, {errors.shape} do not agree')
    normal = np.stack((-np.sin(yaw), np.cos(yaw)), axis=1)
    poses = xy + errors[:, E_D, None] * normal
    heading = yaw + errors[:, E_H]
    if error_definition == 'slip_aware':
        heading = heading - beta_hat
    return poses, np.arctan2(np.sin(heading), np.cos(heading))
