"""
Slip estimation with an extended Kalman filter (Nayl et al., MED 2012, §II.B, §III).

The paper switches its controllers on the estimated slip and names the extended Kalman filter
as the estimator; this module is that filter, built on filterpy's ``ExtendedKalmanFilter`` with
the nonlinear prediction supplied here (filterpy's own predict is linear).

State ``s = [x_f, y_f, theta_f, gamma, alpha, beta]``: the front axle pose and the articulation
angle of :mod:`lhd_smpc.vehicle`, and the rear (``alpha``) and front (``beta``) slip angles.
Process: the simulator's slip kinematics (eqs. 9, 10, 14, ``dgamma/dt = u``) with the known
inputs ``v`` (wheel speed) and ``u = dgamma/dt`` (articulation rate), and slip as a random walk
``dalpha/dt = w_alpha``, ``dbeta/dt = w_beta``. Measurement ``z = [x_f, y_f, theta_f, gamma]``
(odometry or localisation, and the articulation encoder).

Observability: the course ``theta_f + beta`` that the position track shows, against the measured
heading, gives ``beta`` (eqs. 9, 10); the yaw rate against the measured articulation gives
``beta - alpha`` (eq. 14). Both are observable whenever ``v != 0``, on a straight line as on a
curve, as long as the heading is measured. At ``v = 0`` neither is: below ``min_speed`` the
slip states are frozen (their gain is zero: a Schmidt update; no process noise), so they neither
drift nor lose covariance.

Slip steps (the paper's "harsh switching" between slip sets) are not a random walk. A small
random walk keeps the steady estimate precise, and a bank of hypothesis filters catches the
steps: every ``change_interval`` a copy of the filter is started with the slip covariance widened
by ``slip_jump_std`` ("the slip changed just now"), and each copy's innovations are scored
against the main filter's. The estimate is the moment-matched mixture of the main filter and the
copies, weighted by their posterior probabilities (prior: ``change_rate`` changes per second);
when a change is more probable than ``change_probability`` the main filter takes over the
mixture and the bank starts again. A step is thus followed with the measurements since its
onset, and while its onset is uncertain the covariance says so.
"""

from collections import Counter
from dataclasses import dataclass, field, fields
import math
from typing import Dict, Optional

from filterpy.kalman import ExtendedKalmanFilter
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.vehicle import VehicleParams
import numpy as np
from scipy.stats import chi2

STATE_SIZE = 6
MEASUREMENT_SIZE = 4
X, Y, THETA, GAMMA, ALPHA, BETA = range(STATE_SIZE)
POSE = slice(0, 4)
SLIP = slice(4, 6)
SLIP_MODELS = ('independent', 'tied')
INPUT_TIMINGS = ('interval_end', 'interval_start')
REJECTION_KINDS = ('non_finite', 'out_of_order', 'gate')

# The measurement picks the first four states: z = H s.
H = np.hstack((np.eye(MEASUREMENT_SIZE), np.zeros((MEASUREMENT_SIZE, 2))))


@dataclass(frozen=True)
class EkfSettings:
    """
    Tuning of :class:`SlipEKF`; every noise is a standard deviation.

    Process noises are spectral densities (standard deviation per square root of a second):
    over an interval ``dt`` a random walk of density ``q`` grows by a variance ``q**2 dt``.

    :param position_std: measurement noise of ``x_f`` and ``y_f`` [m]
    :param heading_std: measurement noise of ``theta_f`` [rad]
    :param articulation_std: measurement noise of ``gamma`` [rad]
    :param position_process_noise: unmodelled motion of the front axle [m/sqrt(s)]
    :param heading_process_noise: unmodelled yaw [rad/sqrt(s)]
    :param articulation_process_noise: articulation rate error [rad/sqrt(s)]
    :param slip_process_noise: random walk of each slip angle, its slow drift
        [rad/sqrt(s)]
    :param slip_jump_std: standard deviation of a slip step, added to each slip angle by a
        change hypothesis [rad]
    :param change_rate: prior rate of slip steps [1/s]; ``0`` switches step detection off
    :param change_interval: time between two change hypotheses [s]
    :param change_window: age at which a change hypothesis is dropped [s]
    :param change_probability: posterior probability of a change at which the main filter
        takes it over [-]
    :param initial_alpha: rear slip at (re-)initialisation [rad]
    :param initial_beta: front slip at (re-)initialisation [rad]
    :param initial_slip_std: standard deviation of the initial slip [rad]
    :param min_speed: below this ``|v|`` the slip states are frozen [m/s]
    :param gate_probability: chi-square gate on the innovation (4 degrees of freedom): a
        measurement whose normalised innovation squared exceeds this quantile is rejected;
        ``1.0`` disables the gate [-]
    :param gate_timeout: after this long with every measurement gated out the filter
        re-initialises the pose from the measurement and widens the slip covariance to its
        initial value (a relocalisation jump the filter cannot follow) [s]
    :param max_interval: a measurement more than this after the previous one re-initialises
        the pose the same way (the held inputs say nothing about a long gap) [s]
    :param max_substep: longest Runge-Kutta step of the prediction [s]
    :param slip_model: ``'independent'`` estimates ``alpha`` and ``beta`` apart (default);
        ``'tied'`` keeps ``alpha = beta`` as the paper assumes (the two states fully correlated)
    :param input_timing: ``'interval_end'``: the inputs given with a measurement were held over
        the interval that ends at it (what a simulator or a differentiated encoder reports);
        ``'interval_start'``: the inputs of the previous measurement were held until this one
    :raises ValueError: naming the field, for a non-finite or out-of-range value or an unknown
        choice
    """

    position_std: float = 0.02
    heading_std: float = 0.005
    articulation_std: float = 0.002
    position_process_noise: float = 0.002
    heading_process_noise: float = 0.0005
    articulation_process_noise: float = 0.002
    slip_process_noise: float = 0.002
    slip_jump_std: float = 0.05
    change_rate: float = 0.02
    change_interval: float = 0.2
    change_window: float = 2.0
    change_probability: float = 0.9
    initial_alpha: float = 0.0
    initial_beta: float = 0.0
    initial_slip_std: float = 0.05
    min_speed: float = 0.1
    gate_probability: float = 0.9999
    gate_timeout: float = 1.0
    max_interval: float = 1.0
    max_substep: float = 0.1
    slip_model: str = 'independent'
    input_timing: str = 'interval_end'

    def __post_init__(self):
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name in ('slip_model', 'input_timing'):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f'{item.name}: expected a number, got {value!r}')
            if not math.isfinite(value):
                raise ValueError(f'{item.name}: must be finite, got {value!r}')
        for name in ('position_std', 'heading_std', 'articulation_std', 'initial_slip_std',
                     'slip_jump_std', 'change_interval', 'change_window', 'gate_timeout',
                     'max_interval', 'max_substep'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'{name}: must be > 0, got {getattr(self, name)!r}')
        for name in ('position_process_noise', 'heading_process_noise',
                     'articulation_process_noise', 'slip_process_noise', 'change_rate',
                     'min_speed'):
            if getattr(self, name) < 0.0:
                raise ValueError(f'{name}: must be >= 0, got {getattr(self, name)!r}')
        for name in ('initial_alpha', 'initial_beta'):
            if abs(getattr(self, name)) >= 0.5 * math.pi:
                raise ValueError(f'{name}: must lie in (-pi/2, pi/2), got {getattr(self, name)!r}')
        for name in ('gate_probability', 'change_probability'):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f'{name}: must lie in (0, 1], got {getattr(self, name)!r}')
        if self.change_rate * self.change_interval >= 1.0:
            raise ValueError('change_rate: the prior probability of a change per '
                             f'change_interval must be < 1, got {self.change_rate!r} * '
                             f'{self.change_interval!r}')
        if self.slip_model not in SLIP_MODELS:
            raise ValueError(
                f'slip_model: expected one of {", ".join(SLIP_MODELS)}, got {self.slip_model!r}')
        if self.input_timing not in INPUT_TIMINGS:
            raise ValueError(f'input_timing: expected one of {", ".join(INPUT_TIMINGS)}, '
                             f'got {self.input_timing!r}')
        if self.slip_model == 'tied' and self.initial_alpha != self.initial_beta:
            raise ValueError('initial_alpha: must equal initial_beta when slip_model is tied, got '
                             f'{self.initial_alpha!r} and {self.initial_beta!r}')

    @property
    def gate_threshold(self):
        """Chi-square bound on the normalised innovation squared (``inf``: no gate)."""
        if self.gate_probability >= 1.0:
            return math.inf
        return float(chi2.ppf(self.gate_probability, MEASUREMENT_SIZE))

    @property
    def measurement_covariance(self):
        """``R = diag(position_std², position_std², heading_std², articulation_std²)``."""
        return np.diag(np.square([self.position_std, self.position_std, self.heading_std,
                                  self.articulation_std]))

    def process_density(self, frozen=False):
        """
        Continuous process noise ``Q_c`` (6 x 6) [unit²/s].

        Slip gets no noise when ``frozen``; in the tied model the two slip noises are one.
        """
        density = np.diag(np.square([
            self.position_process_noise, self.position_process_noise,
            self.heading_process_noise, self.articulation_process_noise, 0.0, 0.0]))
        if not frozen:
            density[SLIP, SLIP] = self._slip_block(self.slip_process_noise ** 2)
        return density

    def initial_slip_covariance(self):
        """Return the initial 2 x 2 covariance of ``[alpha, beta]``."""
        return self._slip_block(self.initial_slip_std ** 2)

    def jump_covariance(self):
        """Return the 2 x 2 covariance a change hypothesis adds to ``[alpha, beta]``."""
        return self._slip_block(self.slip_jump_std ** 2)

    def _slip_block(self, variance):
        if self.slip_model == 'tied':
            return np.full((2, 2), variance)
        return np.diag([variance, variance])


@dataclass(frozen=True)
class SlipEstimate:
    """
    The filter's answer to one measurement.

    :param stamp: time of the estimate (the measurement's stamp) [s]
    :param alpha: rear slip estimate [rad]
    :param beta: front slip estimate [rad]
    :param covariance: 2 x 2 covariance of ``[alpha, beta]`` [rad²]
    :param state: the full state ``[x_f, y_f, theta_f, gamma, alpha, beta]``
    :param state_covariance: its 6 x 6 covariance ``P``
    :param accepted: this measurement was fused
    :param frozen: the slip states were frozen (speed below ``min_speed``)
    :param reason: why this measurement was not fused (``''`` if it was)
    :param nis: normalised innovation squared of this measurement (``nan`` if none)
    :param rejected: rejections so far by kind (``non_finite``, ``out_of_order``, ``gate``)
    :param reinitialised: pose re-initialisations so far (gap or gate timeout)
    :param change_probability: posterior probability that the slip stepped within the last
        ``change_window`` [-]
    :param changes: slip steps taken over so far
    """

    stamp: float
    alpha: float
    beta: float
    covariance: np.ndarray
    state: np.ndarray
    state_covariance: np.ndarray
    accepted: bool
    frozen: bool
    reason: str = ''
    nis: float = math.nan
    rejected: Dict[str, int] = field(default_factory=dict)
    reinitialised: int = 0
    change_probability: float = 0.0
    changes: int = 0

    @property
    def std(self):
        """Return the standard deviations ``(sigma_alpha, sigma_beta)`` [rad]."""
        return tuple(float(s) for s in np.sqrt(np.maximum(np.diag(self.covariance), 0.0)))


def derivative_and_jacobian(state, speed, gamma_rate, params):
    """
    Process model ``ds/dt = f(s, v, u)`` and its Jacobian ``A = df/ds`` (analytic).

    With ``D = l_f cos(gamma - alpha) + l_r cos(alpha)`` and ``N = v sin(gamma + beta - alpha)
    + l_r u cos(alpha)``: ``dx/dt = v cos(theta + beta)``, ``dy/dt = v sin(theta + beta)``
    (eqs. 9, 10), ``dtheta/dt = N / D`` (eq. 14), ``dgamma/dt = u``, ``dalpha/dt = dbeta/dt = 0``.

    :param state: ``[x_f, y_f, theta_f, gamma, alpha, beta]``
    :return: ``(f (6,), A (6, 6))``
    """
    _, _, theta, gamma, alpha, beta = state
    l_f, l_r = params.l_f, params.l_r
    course = theta + beta
    cos_course, sin_course = math.cos(course), math.sin(course)
    turn = gamma + beta - alpha
    cos_turn = math.cos(turn)
    cos_alpha, sin_alpha = math.cos(alpha), math.sin(alpha)
    hinge = gamma - alpha
    sin_hinge = math.sin(hinge)
    denominator = l_f * math.cos(hinge) + l_r * cos_alpha
    omega = (speed * math.sin(turn) + l_r * gamma_rate * cos_alpha) / denominator
    derivative = np.array((speed * cos_course, speed * sin_course, omega, gamma_rate, 0.0, 0.0))
    jacobian = np.zeros((STATE_SIZE, STATE_SIZE))
    jacobian[X, THETA] = jacobian[X, BETA] = -speed * sin_course
    jacobian[Y, THETA] = jacobian[Y, BETA] = speed * cos_course
    # d omega / d gamma = (v cos(turn) - omega dD/dgamma) / D, dD/dgamma = -l_f sin(hinge)
    jacobian[THETA, GAMMA] = (speed * cos_turn + omega * l_f * sin_hinge) / denominator
    # d omega / d alpha: dN/dalpha = -v cos(turn) - l_r u sin(alpha),
    # dD/dalpha = l_f sin(hinge) - l_r sin(alpha)
    jacobian[THETA, ALPHA] = (-speed * cos_turn - l_r * gamma_rate * sin_alpha
                              - omega * (l_f * sin_hinge - l_r * sin_alpha)) / denominator
    jacobian[THETA, BETA] = speed * cos_turn / denominator
    return derivative, jacobian


def _rates(theta, gamma, alpha, beta, speed, gamma_rate, l_f, l_r, sensitivities):
    """
    Right-hand side of the pose and its sensitivities, for :func:`transition`.

    ``sensitivities = (th_g, th_a, th_b, x_t, x_g, x_a, x_b, y_t, y_g, y_a, y_b)``: the
    derivatives of ``theta``, ``x``, ``y`` with respect to the initial ``theta`` (``t``),
    ``gamma`` (``g``) and the slip ``alpha`` (``a``), ``beta`` (``b``); the other entries of the
    Jacobian are constant (``gamma(t) = gamma_0 + u t``, the slip is held).
    """
    th_g, th_a, th_b = sensitivities[0], sensitivities[1], sensitivities[2]
    course = theta + beta
    v_cos, v_sin = speed * math.cos(course), speed * math.sin(course)
    turn = gamma + beta - alpha
    v_cos_turn = speed * math.cos(turn)
    cos_alpha, sin_alpha = math.cos(alpha), math.sin(alpha)
    hinge = gamma - alpha
    l_f_sin_hinge = l_f * math.sin(hinge)
    denominator = l_f * math.cos(hinge) + l_r * cos_alpha
    omega = (speed * math.sin(turn) + l_r * gamma_rate * cos_alpha) / denominator
    omega_g = (v_cos_turn + omega * l_f_sin_hinge) / denominator
    omega_a = (-v_cos_turn - l_r * gamma_rate * sin_alpha
               - omega * (l_f_sin_hinge - l_r * sin_alpha)) / denominator
    omega_b = v_cos_turn / denominator
    return (v_cos, v_sin, omega, omega_g, omega_a, omega_b,
            -v_sin, -v_sin * th_g, -v_sin * th_a, -v_sin * (th_b + 1.0),
            v_cos, v_cos * th_g, v_cos * th_a, v_cos * (th_b + 1.0))


def transition(state, duration, speed, gamma_rate, params, max_substep=0.1):
    """
    Propagate the state over ``duration`` with the inputs held; return it and its Jacobian.

    Classical Runge-Kutta on the state together with its sensitivity ``dF/dt = A F``
    (:func:`derivative_and_jacobian`, written out for the entries that are not constant);
    the returned ``F`` is then the exact Jacobian of the returned discrete map (Runge-Kutta
    methods commute with linearisation), so the covariance propagates with the map the state
    uses.

    :param duration: [s], >= 0
    :param max_substep: longest Runge-Kutta step [s]
    :return: ``(next_state (6,), F (6, 6))``
    """
    x, y, theta, gamma, alpha, beta = (float(value) for value in state)
    values = [x, y, theta] + [0.0] * 11
    if duration > 0.0:
        steps = max(1, math.ceil(duration / max_substep - 1e-9))
        h = duration / steps
        v, u, l_f, l_r = float(speed), float(gamma_rate), params.l_f, params.l_r
        for _ in range(steps):
            k1 = _rates(values[2], gamma, alpha, beta, v, u, l_f, l_r, values[3:])
            mid = [a + 0.5 * h * b for a, b in zip(values, k1)]
            k2 = _rates(mid[2], gamma + 0.5 * h * u, alpha, beta, v, u, l_f, l_r, mid[3:])
            mid = [a + 0.5 * h * b for a, b in zip(values, k2)]
            k3 = _rates(mid[2], gamma + 0.5 * h * u, alpha, beta, v, u, l_f, l_r, mid[3:])
            end = [a + h * b for a, b in zip(values, k3)]
            k4 = _rates(end[2], gamma + h * u, alpha, beta, v, u, l_f, l_r, end[3:])
            sixth = h / 6.0
            values = [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(values, k1, k2, k3, k4)]
            gamma += h * u
    x, y, theta, th_g, th_a, th_b, x_t, x_g, x_a, x_b, y_t, y_g, y_a, y_b = values
    jacobian = np.array((
        (1.0, 0.0, x_t, x_g, x_a, x_b),
        (0.0, 1.0, y_t, y_g, y_a, y_b),
        (0.0, 0.0, 1.0, th_g, th_a, th_b),
        (0.0, 0.0, 0.0, 1.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)))
    return np.array((x, y, theta, gamma, alpha, beta)), jacobian


def residual(z, predicted):
    """Innovation ``z - h(s)`` with the heading difference wrapped to (-pi, pi]."""
    difference = np.asarray(z, dtype=float) - np.asarray(predicted, dtype=float)
    difference[THETA] = _wrap(float(difference[THETA]))
    return difference


def _wrap(angle):
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def discrete_process_noise(density, jac, duration):
    """Trapezoidal ``Q_d = (F Q_c F' + Q_c) dt / 2`` of a continuous density ``Q_c``."""
    return 0.5 * duration * (jac @ density @ jac.T + density)


def _measurement_jacobian(_state):
    return H


class _Filter(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction of :func:`transition`."""

    def __init__(self, params):
        super().__init__(dim_x=STATE_SIZE, dim_z=MEASUREMENT_SIZE)
        self.params = params

    def predict_x(self, u=0):
        """
        Propagate ``x`` over ``u = (duration, speed, gamma_rate, max_substep, density)``.

        Sets ``F`` and the discrete ``Q`` (which depends on ``F``), both of which filterpy's
        ``predict`` then uses for ``P = F P F' + Q``.
        """
        duration, speed, gamma_rate, max_substep, density = u
        state, self.F = transition(self.x[:, 0], duration, speed, gamma_rate, self.params,
                                   max_substep)
        self.Q = discrete_process_noise(density, self.F, duration)
        state[THETA] = _wrap(float(state[THETA]))
        self.x = state.reshape(STATE_SIZE, 1)


def _column_residual(z, predicted):
    return residual(z[:, 0], predicted[:, 0]).reshape(-1, 1)


@dataclass
class _Hypothesis:
    """A copy of the filter that assumes the slip stepped at ``start``."""

    start: float
    x: np.ndarray
    P: np.ndarray
    log_odds: float = 0.0


def _measurement_column(state):
    return (H @ state[:, 0]).reshape(-1, 1)


def mixture(weights, states, covariances):
    """
    Moment-match a Gaussian mixture: return its mean and covariance.

    The heading components are unwrapped around the heaviest component's before averaging.
    """
    weights = np.asarray(weights, dtype=float)
    states = np.array(states, dtype=float)
    reference = states[int(np.argmax(weights)), THETA]
    states[:, THETA] = reference + wrap_angle(states[:, THETA] - reference)
    mean = weights @ states
    spread = states - mean
    covariance = np.einsum('k,kij->ij', weights, np.asarray(covariances)) + (
        (weights[:, None] * spread).T @ spread)
    mean[THETA] = wrap_angle(float(mean[THETA]))
    return mean, 0.5 * (covariance + covariance.T)


class SlipEKF:
    """
    Extended Kalman filter for the slip angles of an articulated vehicle.

    Feed it every measurement with :meth:`step`; it predicts to the measurement's stamp with
    the inputs held (see ``EkfSettings.input_timing``), gates and fuses the measurement, and
    returns a :class:`SlipEstimate`. The first valid measurement initialises the pose (slip from
    the settings). Rejected, never fused: non-finite stamps, measurements or inputs
    (``non_finite``; time does not advance), stamps not after the last one (``out_of_order``),
    and innovations beyond the chi-square gate (``gate``; the state is still predicted). Slip
    steps are caught by the bank of change hypotheses described in the module docstring.

    :param params: vehicle geometry (``l_f``, ``l_r`` are used)
    :param settings: tuning
    """

    def __init__(self, params: VehicleParams = VehicleParams(),
                 settings: EkfSettings = EkfSettings()):
        if not isinstance(params, VehicleParams):
            raise ValueError(f'params: expected VehicleParams, got {type(params).__name__}')
        self.params = params
        self._filter = _Filter(params)
        self._engine = _Filter(params)
        self._hypotheses = []
        self.update_settings(settings)
        self.reset()

    def update_settings(self, settings: EkfSettings):
        """Change the tuning; the state, covariance and counts are kept."""
        if not isinstance(settings, EkfSettings):
            raise ValueError(f'settings: expected EkfSettings, got {type(settings).__name__}')
        self.settings = settings
        self._gate = settings.gate_threshold
        self._density = {frozen: settings.process_density(frozen) for frozen in (False, True)}
        self._filter.R = self._engine.R = settings.measurement_covariance

    def reset(self, z=None, stamp=None, alpha=None, beta=None):
        """
        Re-initialise the filter and zero its counts.

        Without ``z`` the next valid measurement initialises the pose. With ``z`` (and
        ``stamp``) the pose is set now. ``alpha``/``beta`` override the initial slip.

        :raises ValueError: ``z`` given without a finite ``stamp``, or not 4 finite values
        """
        self.rejected = Counter(dict.fromkeys(REJECTION_KINDS, 0))
        self.reinitialised = 0
        self.changes = 0
        self.stamp = None
        self._last_accepted = None
        self._previous_inputs = None
        self._hypotheses = []
        self._change_probability = 0.0
        self._initial_slip = (
            self.settings.initial_alpha if alpha is None else float(alpha),
            self.settings.initial_beta if beta is None else float(beta))
        if z is None:
            return
        z = np.asarray(z, dtype=float)
        if z.shape != (MEASUREMENT_SIZE,) or not np.all(np.isfinite(z)):
            raise ValueError(f'z: expected 4 finite values [x, y, theta, gamma], got {z!r}')
        if stamp is None or not math.isfinite(stamp):
            raise ValueError(f'stamp: expected a finite time with z, got {stamp!r}')
        self._initialise(float(stamp), z)

    @property
    def initialised(self):
        """Whether a measurement has set the pose since the last reset."""
        return self.stamp is not None

    @property
    def x(self):
        """State ``[x_f, y_f, theta_f, gamma, alpha, beta]`` of the main filter (a copy)."""
        return self._filter.x[:, 0].copy()

    @property
    def P(self):  # noqa: N802 - the customary name of the covariance
        """State covariance of the main filter (a copy)."""
        return self._filter.P.copy()

    @property
    def hypotheses(self):
        """Return the number of change hypotheses running."""
        return len(self._hypotheses)

    def notify_change(self):
        """
        Tell the filter the slip has just changed (e.g. the vehicle entered a mapped wet patch).

        Widens the slip covariance by ``slip_jump_std`` now, as a change hypothesis would, and
        drops the running hypotheses. Nothing happens before the first measurement.
        """
        if not self.initialised:
            return
        self._filter.P[SLIP, SLIP] += self.settings.jump_covariance()
        self._hypotheses = []
        self._change_probability = 0.0

    def estimate(self):
        """Return the current estimate without a measurement (``None`` before the first)."""
        if not self.initialised:
            return None
        return self._estimate(False, False, 'no measurement')

    def step(self, stamp, z, speed, gamma_rate) -> Optional[SlipEstimate]:
        """
        Predict to ``stamp`` and fuse the measurement ``z``.

        :param stamp: measurement time [s]; must be after the previous one
        :param z: ``[x_f, y_f, theta_f, gamma]`` [m, m, rad, rad]
        :param speed: front wheel speed ``v`` [m/s] (as wheel odometry reports it: no slip)
        :param gamma_rate: articulation rate ``u`` [rad/s]
        :return: the estimate at ``stamp`` (at the last valid stamp for a rejected
            non-finite or out-of-order measurement); ``None`` while no valid measurement has
            initialised the filter
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        try:
            values = (float(stamp), float(speed), float(gamma_rate))
        except (TypeError, ValueError):
            return self._reject('non_finite', 'stamp, speed and gamma_rate must be numbers')
        if z.shape != (MEASUREMENT_SIZE,):
            return self._reject(
                'non_finite', f'z: expected 4 values [x, y, theta, gamma], got shape {z.shape}')
        if not (np.all(np.isfinite(z)) and all(math.isfinite(v) for v in values)):
            names = [name for name, value in zip(('x', 'y', 'theta', 'gamma'), z)
                     if not math.isfinite(value)]
            names += [name for name, value in zip(('stamp', 'speed', 'gamma_rate'), values)
                      if not math.isfinite(value)]
            return self._reject('non_finite', 'non-finite ' + ', '.join(names))
        stamp, speed, gamma_rate = values
        minimum = self.settings.min_speed
        if not self.initialised:
            self._initialise(stamp, z)
            self._previous_inputs = (speed, gamma_rate)
            return self._estimate(True, abs(speed) < minimum)
        if stamp <= self.stamp:
            return self._reject('out_of_order',
                                f'stamp {stamp:.9f} s is not after {self.stamp:.9f} s')
        held = (speed, gamma_rate)
        if self.settings.input_timing == 'interval_start':
            held = self._previous_inputs
        self._previous_inputs = (speed, gamma_rate)
        frozen = abs(held[0]) < minimum or abs(speed) < minimum
        duration = stamp - self.stamp
        if duration > self.settings.max_interval:
            self._reinitialise_pose(stamp, z)
            return self._estimate(True, frozen)
        self.stamp = stamp
        accepted, nis, log_likelihood = self._advance(self._filter, duration, z, held, frozen)
        self._update_hypotheses(duration, z, held, frozen, log_likelihood)
        if accepted:
            self._last_accepted = stamp
            return self._estimate(True, frozen, nis=nis)
        if stamp - self._last_accepted > self.settings.gate_timeout:
            self._reinitialise_pose(stamp, z)
            return self._reject('gate', f'innovation {nis:.3g} > {self._gate:.3g} for longer '
                                'than gate_timeout: pose re-initialised', frozen, nis)
        return self._reject('gate', f'normalised innovation squared {nis:.3g} exceeds '
                            f'{self._gate:.3g}', frozen, nis)

    def _advance(self, filt, duration, z, held, frozen):
        """
        Predict one filter over ``duration`` and fuse ``z`` unless it fails the gate.

        :return: ``(accepted, nis, log_likelihood)``: the normalised innovation squared and
            the Gaussian log-likelihood of the innovation (without the constant), with the
            innovation capped at the gate so that one outlier weighs a bounded amount
        """
        speed, gamma_rate = held
        filt.predict(u=(duration, speed, gamma_rate, self.settings.max_substep,
                        self._density[frozen]))
        innovation = residual(z, filt.x[:4, 0])
        covariance = filt.P[:4, :4] + filt.R
        inverse = np.linalg.inv(covariance)
        nis = float(innovation @ inverse @ innovation)
        log_likelihood = -0.5 * (min(nis, self._gate) + math.log(np.linalg.det(covariance)))
        if not nis <= self._gate:
            filt.P = 0.5 * (filt.P + filt.P.T)
            return False, nis, log_likelihood
        if frozen:
            self._schmidt_update(filt, innovation, inverse)
        else:
            filt.update(z.reshape(-1, 1), _measurement_jacobian, _measurement_column,
                        residual=_column_residual)
        self._tie(filt)
        filt.x[THETA, 0] = _wrap(float(filt.x[THETA, 0]))
        filt.P = 0.5 * (filt.P + filt.P.T)
        return True, nis, log_likelihood

    def _update_hypotheses(self, duration, z, held, frozen, main_log_likelihood):
        """Advance the change hypotheses, weigh them, take a change over when probable."""
        settings = self.settings
        if frozen or settings.change_rate <= 0.0:
            self._hypotheses = []
            self._change_probability = 0.0
            return
        engine = self._engine
        kept = []
        for hypothesis in self._hypotheses:
            if self.stamp - hypothesis.start > settings.change_window + 1e-9:
                continue
            engine.x = hypothesis.x.reshape(-1, 1)
            engine.P = hypothesis.P
            _, _, log_likelihood = self._advance(engine, duration, z, held, frozen)
            hypothesis.x = engine.x[:, 0].copy()
            hypothesis.P = engine.P.copy()
            hypothesis.log_odds += log_likelihood - main_log_likelihood
            kept.append(hypothesis)
        self._hypotheses = kept
        weights = self._weights()
        self._change_probability = float(1.0 - weights[0])
        if self._hypotheses and self._change_probability >= settings.change_probability:
            state, covariance = self._mixture(weights)
            self._filter.x = state.reshape(-1, 1)
            self._filter.P = covariance
            self._tie(self._filter)
            self._hypotheses = []
            self._change_probability = 0.0
            self.changes += 1
        if not self._hypotheses or (
                self.stamp - self._hypotheses[-1].start >= settings.change_interval - 1e-9):
            covariance = self._filter.P.copy()
            covariance[SLIP, SLIP] += settings.jump_covariance()
            self._hypotheses.append(_Hypothesis(self.stamp, self._filter.x[:, 0].copy(),
                                                covariance))

    def _weights(self):
        """Posterior weights of [no change, hypothesis 1, ...]."""
        prior = self.settings.change_rate * self.settings.change_interval
        log_weights = np.array([0.0] + [math.log(prior) + hypothesis.log_odds
                                        for hypothesis in self._hypotheses])
        weights = np.exp(log_weights - log_weights.max())
        return weights / weights.sum()

    def _mixture(self, weights):
        states = [self._filter.x[:, 0]] + [hypothesis.x for hypothesis in self._hypotheses]
        covariances = [self._filter.P] + [hypothesis.P for hypothesis in self._hypotheses]
        return mixture(weights, states, covariances)

    def _schmidt_update(self, filt, innovation, inverse):
        """Fuse into the pose only: slip gain zero, covariance by the Joseph form (any gain)."""
        gain = filt.P @ H.T @ inverse
        gain[SLIP, :] = 0.0
        filt.x = filt.x + (gain @ innovation).reshape(-1, 1)
        factor = np.eye(STATE_SIZE) - gain @ H
        filt.P = factor @ filt.P @ factor.T + gain @ filt.R @ gain.T

    def _tie(self, filt):
        """In the tied model keep ``alpha = beta`` and their covariance rows equal."""
        if self.settings.slip_model != 'tied':
            return
        mean = 0.5 * (filt.x[ALPHA, 0] + filt.x[BETA, 0])
        filt.x[ALPHA, 0] = filt.x[BETA, 0] = mean
        row = 0.5 * (filt.P[ALPHA, :] + filt.P[BETA, :])
        variance = 0.5 * (row[ALPHA] + row[BETA])
        row[ALPHA] = row[BETA] = variance
        filt.P[ALPHA, :] = filt.P[BETA, :] = row
        filt.P[:, ALPHA] = filt.P[:, BETA] = row

    def _initialise(self, stamp, z):
        state = np.empty(STATE_SIZE)
        state[POSE] = z
        state[THETA] = wrap_angle(float(z[THETA]))
        state[ALPHA], state[BETA] = self._initial_slip
        covariance = np.zeros((STATE_SIZE, STATE_SIZE))
        covariance[POSE, POSE] = self.settings.measurement_covariance
        covariance[SLIP, SLIP] = self.settings.initial_slip_covariance()
        self._set(stamp, state, covariance)

    def _reinitialise_pose(self, stamp, z):
        """Pose from ``z``; slip kept, its covariance widened to at least the initial one."""
        state = self._filter.x[:, 0].copy()
        state[POSE] = z
        state[THETA] = wrap_angle(float(z[THETA]))
        covariance = np.zeros((STATE_SIZE, STATE_SIZE))
        covariance[POSE, POSE] = self.settings.measurement_covariance
        slip = self._filter.P[SLIP, SLIP]
        initial = self.settings.initial_slip_covariance()
        covariance[SLIP, SLIP] = initial if np.trace(slip) < np.trace(initial) else slip
        self._set(stamp, state, covariance)
        self.reinitialised += 1

    def _set(self, stamp, state, covariance):
        self._filter.x = state.reshape(STATE_SIZE, 1)
        self._filter.P = covariance
        self.stamp = stamp
        self._last_accepted = stamp
        self._hypotheses = []
        self._change_probability = 0.0

    def _estimate(self, accepted, frozen, reason='', nis=math.nan):
        if self._hypotheses:
            state, covariance = self._mixture(self._weights())
        else:
            state, covariance = self.x, self.P
        return SlipEstimate(
            stamp=self.stamp, alpha=float(state[ALPHA]), beta=float(state[BETA]),
            covariance=covariance[SLIP, SLIP].copy(), state=state, state_covariance=covariance,
            accepted=accepted, frozen=frozen, reason=reason, nis=nis,
            rejected=dict(self.rejected), reinitialised=self.reinitialised,
            change_probability=self._change_probability, changes=self.changes)

    def _reject(self, kind, reason, frozen=False, nis=math.nan):
        """Count a rejection; return the estimate as it stands (``None`` before the first)."""
        self.rejected[kind] += 1
        if not self.initialised:
            return None
        return self._estimate(False, frozen, f'{kind}: {reason}', nis)
