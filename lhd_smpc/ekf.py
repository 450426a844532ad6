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
against the main filter's; its posterior odds start at the prior (``change_rate`` changes per
second). When a new change is more probable than ``change_probability`` the most probable copy
becomes the main filter and the other copies stay as alternative onsets of that change, scored
against it (the onset is often uncertain by a tenth of a second for a while, and a filter
started at the wrong one is biased); an alternative that becomes more probable than the main
filter takes its place. New changes are dropped at the age ``change_window``, alternative
onsets at twice that. Collapsing the bank into one Gaussian instead would throw away what the
data say about the onset and settle about twice as slowly (``python -m lhd_smpc.benchmarks
ekf``).

The estimate decides whether a new change happened: while a new change is less probable than
not, its mean is the mixture of the main filter and its alternatives, otherwise that of the new
changes. A barely supported new change thus does not pull the estimate (a hypothesis a few
measurements old has a wild slip mean), and its covariance is the mean square error of that mean
under the whole mixture, so the 3 sigma bound still covers every hypothesis.

The pose the filter tracks is published as well (:func:`filtered_pose`: the state and
covariance of ``[x_f, y_f, theta_f]``; :func:`gated_pose`: the fix itself where the gate took
it). A fix the gate rejects moves neither: through a localisation glitch both follow the model's
prediction. Only when every fix has been gated out for ``gate_timeout`` is the pose
re-initialised from the fixes (a relocalisation); the track from before is then predicted on
for a while, and the first fix that fits it again, while the new track rejects it, brings it
back, so a glitch that outlasts the timeout does not lock the true pose out afterwards.

Cost: the main filter is filterpy's (predicted and updated with filterpy's arithmetic, without
its copies of prior, posterior and measurement: ``_Filter.propagate``, ``_Filter.fuse``); the
hypotheses are the same filter on other states, so
they are predicted and updated together in one pass of numpy array operations
(:func:`transition_batch`: all states at once, the main filter's prediction in the same batch;
batched gate and update): a step with ten hypotheses costs about a third of one with a filterpy
filter per hypothesis (``SlipEKF(bank='filters')``, kept as the reference the vectorised bank is
tested against; ``python -m lhd_smpc.benchmarks ekf`` times both).
"""

from collections import Counter
from dataclasses import dataclass, field, fields
import functools
import math
from typing import Dict, Optional

from filterpy.kalman import ExtendedKalmanFilter
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.validation import finite_number
from lhd_smpc.vehicle import VehicleParams, yaw_rate
import numpy as np
from scipy import linalg
from scipy.stats import chi2

STATE_SIZE = 6
MEASUREMENT_SIZE = 4
X, Y, THETA, GAMMA, ALPHA, BETA = range(STATE_SIZE)
POSE = slice(0, 4)
SLIP = slice(4, 6)
PLANAR = [X, Y, THETA]  # the planar pose of the front body
SLIP_MODELS = ('independent', 'tied')
INPUT_TIMINGS = ('interval_end', 'interval_start')
REJECTION_KINDS = ('non_finite', 'out_of_order', 'gate')
# An alternative onset of a change taken over lives this many change_window.
ALTERNATIVE_LIFETIME = 2.0
# The track from before a gate-timeout re-initialisation is kept this many gate_timeout.
HELD_LIFETIME = 2.0

# The measurement picks the first four states: z = H s.
H = np.hstack((np.eye(MEASUREMENT_SIZE), np.zeros((MEASUREMENT_SIZE, 2))))
_H_T = H.T
# The 4 x 4 inverse filterpy's update uses.
_inverse = linalg.inv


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
    :param change_interval: time between two change hypotheses (at most one per measurement)
        [s]
    :param change_window: age at which a new-change hypothesis is dropped; an alternative onset
        of a change taken over is kept twice as long [s]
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
        initial value (a relocalisation jump the filter cannot follow); the track from before
        is predicted on for twice as long, and a measurement that fits it while the new one
        gates it out brings it back (the jump was a glitch that outlasted the timeout) [s]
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
    change_interval: float = 0.04
    change_window: float = 2.0
    change_probability: float = 0.9
    initial_alpha: float = 0.0
    initial_beta: float = 0.0
    initial_slip_std: float = 0.05
    min_speed: float = 0.1
    gate_probability: float = 0.9999
    gate_timeout: float = 2.0
    max_interval: float = 1.0
    max_substep: float = 0.1
    slip_model: str = 'independent'
    input_timing: str = 'interval_end'

    def __post_init__(self):
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name in ('slip_model', 'input_timing'):
                continue
            finite_number(item.name, value)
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
    :param reacquired: returns to the track from before a gate-timeout re-initialisation so
        far (``EkfSettings.gate_timeout``)
    :param change_probability: posterior probability that the slip stepped again (a new change
        hypothesis, started within the last ``change_window``) [-]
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
    reacquired: int = 0
    change_probability: float = 0.0
    changes: int = 0

    @property
    def std(self):
        """Return the standard deviations ``(sigma_alpha, sigma_beta)`` [rad]."""
        return tuple(float(s) for s in np.sqrt(np.maximum(np.diag(self.covariance), 0.0)))


@dataclass(frozen=True)
class FilteredPose:
    """
    The filtered pose of the front body at one measurement (what ``odometry/filtered`` carries).

    :param stamp: the measurement's stamp [s]
    :param x: front axle position ``x_f`` [m]
    :param y: front axle position ``y_f`` [m]
    :param yaw: front body heading ``theta_f`` in (-pi, pi] [rad]
    :param covariance: 3 x 3 covariance of ``[x_f, y_f, theta_f]`` [m², m rad, rad²]
    :param speed: the wheel speed as measured (signed) [m/s]
    :param yaw_rate: ``dtheta_f/dt`` of eq. 14 at the estimated state and the measured
        articulation rate [rad/s]
    :param accepted: the measurement was fused (else the pose is the model's prediction)
    """

    stamp: float
    x: float
    y: float
    yaw: float
    covariance: np.ndarray
    speed: float
    yaw_rate: float
    accepted: bool


def filtered_pose(estimate, speed, gamma_rate, params):
    """
    Return the :class:`FilteredPose` of a :class:`SlipEstimate`.

    The pose and its covariance are the ``[x_f, y_f, theta_f]`` block of the estimate's state
    and ``P``: a measurement the gate rejected does not move them (the prediction through it
    does). The yaw rate is eq. 14 (:func:`lhd_smpc.vehicle.yaw_rate`) at the estimated
    articulation and slip with the measured ``speed`` and ``gamma_rate``.

    :param estimate: the filter's answer to one measurement
    :param speed: the wheel speed given with the measurement [m/s]
    :param gamma_rate: the articulation rate given with it [rad/s]
    :param params: :class:`~lhd_smpc.vehicle.VehicleParams` of the filter
    """
    state = estimate.state
    covariance = estimate.state_covariance[np.ix_(PLANAR, PLANAR)]
    rate = yaw_rate(float(state[GAMMA]), float(speed), float(gamma_rate), float(state[ALPHA]),
                    float(state[BETA]), params)
    return FilteredPose(stamp=estimate.stamp, x=float(state[X]), y=float(state[Y]),
                        yaw=float(state[THETA]), covariance=0.5 * (covariance + covariance.T),
                        speed=float(speed), yaw_rate=float(rate), accepted=estimate.accepted)


def gated_pose(estimate, z, speed, gamma_rate, params, settings):
    """
    Return the measured pose where the filter fused ``z``, else the filtered one.

    The fix itself, with its covariance ``R`` (``settings.measurement_covariance``), when the
    gate took it; the model's prediction (:func:`filtered_pose`) when it rejected it. A glitch
    moves nothing, as in the filtered pose, but a good fix passes unsmoothed and without the
    filter's lag: with one fix per control period there is little noise to smooth and the lag
    after a slip step costs more (README, node ``tracking_error``).

    :param z: the measurement ``[x_f, y_f, theta_f, gamma]`` given with the estimate
    """
    pose = filtered_pose(estimate, speed, gamma_rate, params)
    if not estimate.accepted:
        return pose
    covariance = settings.measurement_covariance[np.ix_(PLANAR, PLANAR)]
    return FilteredPose(stamp=pose.stamp, x=float(z[X]), y=float(z[Y]),
                        yaw=wrap_angle(float(z[THETA])), covariance=covariance,
                        speed=pose.speed, yaw_rate=pose.yaw_rate, accepted=True)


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


def _substeps(duration, max_substep):
    """Return ``(count, length)`` of the equal Runge-Kutta steps over ``duration``."""
    steps = max(1, math.ceil(duration / max_substep - 1e-9))
    return steps, duration / steps


def transition(state, duration, speed, gamma_rate, params, max_substep=0.1):
    """
    Propagate the state over ``duration`` with the inputs held; return it and its Jacobian.

    Classical Runge-Kutta on the state together with its sensitivity ``dF/dt = A F``
    (:func:`derivative_and_jacobian`); the returned ``F`` is then the exact Jacobian of the
    returned discrete map (Runge-Kutta methods commute with linearisation), so the covariance
    propagates with the map the state uses.

    Written out for this model: the yaw rate of eq. 14 depends on neither the position nor the
    heading, and ``gamma(t) = gamma_0 + u t``, so within a step its four stages need the yaw rate
    (and its derivatives by ``gamma``, ``alpha``, ``beta``) at three instants only, the start,
    middle and end, the middle one shared by stages 2 and 3 and the end one by the next step's
    first stage; the heading, its sensitivities and then the position follow as sums over the
    stages. The arithmetic is that of the Runge-Kutta stages, in another order.
    :func:`transition_batch` does the same for many states at once.

    :param duration: [s], >= 0
    :param max_substep: longest Runge-Kutta step [s]
    :return: ``(next_state (6,), F (6, 6))``
    """
    x, y, theta, gamma, alpha, beta = (float(value) for value in state)
    if not duration > 0.0:
        return np.array((x, y, theta, gamma, alpha, beta)), np.eye(STATE_SIZE)
    steps, h = _substeps(duration, max_substep)
    v, u, l_f, l_r = float(speed), float(gamma_rate), params.l_f, params.l_r
    cos_alpha, sin_alpha = math.cos(alpha), math.sin(alpha)
    push, pull, l_r_sin_alpha = l_r * u * cos_alpha, l_r * u * sin_alpha, l_r * sin_alpha
    l_r_cos_alpha = l_r * cos_alpha
    slip = beta - alpha
    half_turn = 0.5 * h * u
    # Yaw rate and its derivatives at gamma_0 + u h j / 2, j = 0..2 steps.
    omega, omega_g, omega_a, omega_b = [], [], [], []
    for j in range(2 * steps + 1):
        articulation = gamma + j * half_turn
        turn = articulation + slip
        hinge = articulation - alpha
        v_cos_turn = v * math.cos(turn)
        l_f_sin_hinge = l_f * math.sin(hinge)
        inverse = 1.0 / (l_f * math.cos(hinge) + l_r_cos_alpha)
        rate = (v * math.sin(turn) + push) * inverse
        omega.append(rate)
        omega_g.append((v_cos_turn + rate * l_f_sin_hinge) * inverse)
        omega_a.append((-v_cos_turn - pull - rate * (l_f_sin_hinge - l_r_sin_alpha)) * inverse)
        omega_b.append(v_cos_turn * inverse)
    th_g = th_a = th_b = 0.0
    x_t = y_t = x_g = y_g = x_a = y_a = x_b = y_b = 0.0
    half, sixth = 0.5 * h, h / 6.0
    scale = sixth * v
    for i in range(steps):
        a, m, e = 2 * i, 2 * i + 1, 2 * i + 2
        # Stage k: heading theta + d_k, weight w_k (1, 2, 2, 1); sensitivities likewise.
        c_sum = s_sum = c_g = s_g = c_a = s_a = c_b = s_b = 0.0
        for weight, d_t, d_g, d_a, d_b in (
                (1.0, 0.0, 0.0, 0.0, 0.0),
                (2.0, half * omega[a], half * omega_g[a], half * omega_a[a], half * omega_b[a]),
                (2.0, half * omega[m], half * omega_g[m], half * omega_a[m], half * omega_b[m]),
                (1.0, h * omega[m], h * omega_g[m], h * omega_a[m], h * omega_b[m])):
            course = theta + d_t + beta
            c, s = weight * math.cos(course), weight * math.sin(course)
            c_sum += c
            s_sum += s
            sens_g, sens_a, sens_b = th_g + d_g, th_a + d_a, th_b + d_b
            c_g += c * sens_g
            s_g += s * sens_g
            c_a += c * sens_a
            s_a += s * sens_a
            c_b += c * sens_b
            s_b += s * sens_b
        x += scale * c_sum
        y += scale * s_sum
        x_t -= scale * s_sum
        y_t += scale * c_sum
        x_g -= scale * s_g
        y_g += scale * c_g
        x_a -= scale * s_a
        y_a += scale * c_a
        x_b -= scale * (s_b + s_sum)
        y_b += scale * (c_b + c_sum)
        theta += sixth * (omega[a] + 4.0 * omega[m] + omega[e])
        th_g += sixth * (omega_g[a] + 4.0 * omega_g[m] + omega_g[e])
        th_a += sixth * (omega_a[a] + 4.0 * omega_a[m] + omega_a[e])
        th_b += sixth * (omega_b[a] + 4.0 * omega_b[m] + omega_b[e])
    jacobian = np.array((
        (1.0, 0.0, x_t, x_g, x_a, x_b),
        (0.0, 1.0, y_t, y_g, y_a, y_b),
        (0.0, 0.0, 1.0, th_g, th_a, th_b),
        (0.0, 0.0, 0.0, 1.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)))
    return np.array((x, y, theta, gamma + steps * (h * u), alpha, beta)), jacobian


@functools.lru_cache(maxsize=16)
def _stage_maps(steps):
    """
    Return the constant maps of :func:`transition_batch` for ``steps`` Runge-Kutta steps.

    - ``angles`` (4, 2 M + 2), ``M = 2 S + 1``: from ``[theta, gamma, alpha, beta]`` to the
      turn ``gamma + beta - alpha`` and the hinge angle ``gamma - alpha`` at the ``M`` half
      steps (before the articulation travelled since the start is added), then
      ``theta + beta`` and ``alpha``;
    - ``stages`` (M, 4 S + 1): from the rates ``r_j`` at ``gamma_0 + u h j / 2`` (times ``h``)
      to the heading (or a sensitivity) at stage ``k`` of step ``i`` (column ``4 i + k``)
      relative to its initial value, and after the ``S`` steps (last column): step ``i``
      adds ``(r_2i + 4 r_2i+1 + r_2i+2) / 6``, its stages sit at ``0``, ``r_2i / 2``,
      ``r_2i+1 / 2`` and ``r_2i+1`` beyond its start;
    - ``weights`` (4 S,): the Runge-Kutta weights ``(1, 2, 2, 1) / 6`` of the stages;
    - ``travel`` (2 M + 2,): ``j / 2`` for the turn and hinge columns, 0 for the others (times
      ``h u`` the articulation travelled).
    """
    points = 2 * steps + 1
    angles = np.zeros((4, 2 * points + 2))
    angles[1, :2 * points] = 1.0              # gamma
    angles[2, :2 * points] = -1.0             # - alpha
    angles[3, :points] = 1.0                  # + beta in the turn
    angles[0, -2] = angles[3, -2] = 1.0       # theta + beta
    angles[2, -1] = 1.0                       # alpha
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
    travel = np.zeros(2 * points + 2)
    travel[:points] = travel[points:2 * points] = 0.5 * np.arange(points)
    for array in (angles, stages, weights, travel):
        array.setflags(write=False)
    return angles, stages, weights, travel


def transition_batch(states, duration, speed, gamma_rate, params, max_substep=0.1):
    """
    Propagate many states with the same inputs at once: :func:`transition` on each row.

    The same Runge-Kutta stages, vectorised over the rows, the steps and the stages, so that
    the bank of change hypotheses costs a few numpy calls instead of a Python loop per
    hypothesis: the angles by one product with a constant matrix, the yaw rate and its
    derivatives at the half steps from them, the stage headings and sensitivities by another
    constant product (:func:`_stage_maps`), and the position and its sensitivities by one
    more; the results agree with :func:`transition` to rounding. Headings are not wrapped.

    :param states: ``(N, 6)``
    :return: ``(next_states (N, 6), F (N, 6, 6))``
    """
    states = np.asarray(states, dtype=float)
    count = states.shape[0]
    jacobians = np.empty((count, STATE_SIZE, STATE_SIZE))
    jacobians[:] = _IDENTITY
    if not duration > 0.0:
        return states.copy(), jacobians
    steps, h = _substeps(duration, max_substep)
    angle_map, stage_map, weights, travel = _stage_maps(steps)
    points = 2 * steps + 1
    v, u, l_f, l_r = float(speed), float(gamma_rate), params.l_f, params.l_r
    angles = states[:, THETA:] @ angle_map + (h * u) * travel
    cosines, sines = np.cos(angles), np.sin(angles)
    cos_turn, sin_turn = cosines[:, :points], sines[:, :points]
    cos_hinge, sin_hinge = cosines[:, points:-2], sines[:, points:-2]
    cos_alpha, sin_alpha = cosines[:, -1:], sines[:, -1:]
    # h times the yaw rate and its derivatives by gamma, alpha, beta: rates (N, 4, M).
    inverse = h / (l_f * cos_hinge + l_r * cos_alpha)
    rates = np.empty((count, 4, points))
    omega, omega_g, omega_a, omega_b = rates[:, 0], rates[:, 1], rates[:, 2], rates[:, 3]
    np.multiply(v * sin_turn + (u * l_r) * cos_alpha, inverse, out=omega)
    np.multiply(v * cos_turn, inverse, out=omega_b)
    np.multiply((l_f / h) * sin_hinge * inverse, omega, out=omega_g)
    omega_g += omega_b
    np.multiply(((l_r / h) * sin_alpha) * (omega - h * u), inverse, out=omega_a)
    omega_a -= omega_g
    # Stage headings and sensitivities relative to the start (N, 4, 4 S) and at the end.
    staged = rates @ stage_map
    course = staged[:, 0, :-1] + angles[:, -2:-1]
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
    c_sums, s_sums = sums[:, 0], sums[:, 1]
    predicted[:, X:THETA] += sums[:, :, 0]
    np.negative(s_sums, out=jacobians[:, X, THETA:])
    jacobians[:, Y, THETA:] = c_sums
    jacobians[:, THETA, GAMMA:] = staged[:, 1:, -1]
    return predicted, jacobians


_IDENTITY = np.eye(STATE_SIZE)
_DIAGONAL = np.arange(STATE_SIZE)
_TWO_PI = 2.0 * math.pi


def residual(z, predicted):
    """Innovation ``z - h(s)`` with the heading difference wrapped to (-pi, pi]."""
    difference = np.asarray(z, dtype=float) - np.asarray(predicted, dtype=float)
    difference[THETA] = _wrap(float(difference[THETA]))
    return difference


def _wrap(angle):
    wrapped = math.remainder(angle, _TWO_PI)
    return math.pi if wrapped == -math.pi else wrapped


def _wrap_array(angles):
    """Wrap an array of angles to (-pi, pi]: the remainder by -2 pi lies in (-2 pi, 0]."""
    return np.remainder(angles - math.pi, -_TWO_PI) + math.pi


def _gate_terms(covariance, noise, innovation):
    """
    Return ``(y' S^-1 y, log det S)`` for ``S = covariance[:4, :4] + diag(noise)``.

    The 4 x 4 Cholesky factor ``S = L L'`` written out on Python floats (at this size a numpy
    call costs more than the arithmetic): ``y' S^-1 y = |L^-1 y|^2``, ``log det S = 2 sum log
    L_ii``. Falls back to numpy if ``S`` is not numerically positive definite.
    """
    (s00, s01, s02, s03), (_, s11, s12, s13), (_, _, s22, s23), (_, _, _, s33) = \
        covariance[:MEASUREMENT_SIZE, :MEASUREMENT_SIZE].tolist()
    r0, r1, r2, r3 = noise.tolist()
    y0, y1, y2, y3 = innovation.tolist()
    try:
        l00 = math.sqrt(s00 + r0)
        l10, l20, l30 = s01 / l00, s02 / l00, s03 / l00
        l11 = math.sqrt(s11 + r1 - l10 * l10)
        l21, l31 = (s12 - l20 * l10) / l11, (s13 - l30 * l10) / l11
        l22 = math.sqrt(s22 + r2 - l20 * l20 - l21 * l21)
        l32 = (s23 - l30 * l20 - l31 * l21) / l22
        l33 = math.sqrt(s33 + r3 - l30 * l30 - l31 * l31 - l32 * l32)
        w0 = y0 / l00
        w1 = (y1 - l10 * w0) / l11
        w2 = (y2 - l20 * w0 - l21 * w1) / l22
        w3 = (y3 - l30 * w0 - l31 * w1 - l32 * w2) / l33
        return (w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3,
                2.0 * (math.log(l00) + math.log(l11) + math.log(l22) + math.log(l33)))
    except (ValueError, ZeroDivisionError):
        matrix = covariance[:MEASUREMENT_SIZE, :MEASUREMENT_SIZE] + np.diag(noise)
        return (float(innovation @ np.linalg.solve(matrix, innovation)),
                math.log(np.linalg.det(matrix)))


def discrete_process_noise(density, jac, duration):
    """Trapezoidal ``Q_d = (F Q_c F' + Q_c) dt / 2`` of a continuous density ``Q_c``."""
    return 0.5 * duration * (jac @ density @ jac.T + density)


class _Filter(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction of :func:`transition`."""

    def __init__(self, params):
        super().__init__(dim_x=STATE_SIZE, dim_z=MEASUREMENT_SIZE)
        self.params = params

    def predict_x(self, u=0):
        """
        Propagate ``x`` over ``u = (duration, speed, gamma_rate, max_substep, density, given)``.

        Sets ``F`` and the discrete ``Q`` (which depends on ``F``), both of which filterpy's
        ``predict`` then uses for ``P = F P F' + Q``. ``given``: ``None``, or the ``(state,
        F)`` of :func:`transition` computed already (a row of :func:`transition_batch`).
        """
        duration, speed, gamma_rate, max_substep, density, given = u
        if given is None:
            state, self.F = transition(self.x[:, 0], duration, speed, gamma_rate, self.params,
                                       max_substep)
        else:
            state, self.F = given[0].copy(), given[1]
        self.Q = discrete_process_noise(density, self.F, duration)
        state[THETA] = _wrap(float(state[THETA]))
        self.x = state.reshape(STATE_SIZE, 1)

    def propagate(self, u):
        """
        Predict as filterpy's ``predict`` does (``predict_x``, then ``P = F P F' + Q``).

        Without filterpy's copies of the prior, which nothing here reads.
        """
        self.predict_x(u)
        self.P = np.dot(self.F, self.P).dot(self.F.T) + self.Q

    def fuse(self, z):
        """
        Update as filterpy's ``update`` does, with ``H``, ``h(s) = H s``, the heading wrapped.

        The same arithmetic (Joseph form ``P = (I - K H) P (I - K H)' + K R K'``), without
        filterpy's argument handling and copies of the measurement and posterior, which
        nothing here reads.

        :param z: the measurement as a column (4, 1)
        """
        pht = np.dot(self.P, _H_T)
        self.S = np.dot(H, pht) + self.R
        self.SI = _inverse(self.S)
        self.K = pht.dot(self.SI)
        self.y = _column_residual(z, self.x[:MEASUREMENT_SIZE])
        self.x = self.x + np.dot(self.K, self.y)
        factor = self._I - np.dot(self.K, H)
        self.P = np.dot(factor, self.P).dot(factor.T) + np.dot(self.K, self.R).dot(self.K.T)


def _column_residual(z, predicted):
    """Column innovation ``z - h(s)`` (4, 1), the heading wrapped: :func:`residual`."""
    difference = z - predicted
    difference[THETA, 0] = _wrap(float(difference[THETA, 0]))
    return difference


def mixture(weights, states, covariances):
    """
    Moment-match a Gaussian mixture: return its mean and covariance.

    The heading components are unwrapped around the heaviest component's before averaging.

    :param weights: ``(K,)``, summing to 1
    :param states: ``(K, 6)``
    :param covariances: ``(K, 6, 6)``
    """
    return _mixture(np.asarray(weights, dtype=float), np.array(states, dtype=float),
                    np.asarray(covariances, dtype=float))


def _mixture(weights, states, covariances, mean_weights=None):
    """
    :func:`mixture` on arrays; ``states`` is changed (its headings unwrapped).

    With ``mean_weights`` the mean is theirs, and the covariance the mixture's mean square
    error about it.
    """
    mean_weights = weights if mean_weights is None else mean_weights
    reference = states[int(mean_weights.argmax()), THETA]
    states[:, THETA] = reference + _wrap_array(states[:, THETA] - reference)
    mean = mean_weights @ states
    spread = states - mean
    count = len(weights)
    covariance = (weights @ covariances.reshape(count, -1)).reshape(STATE_SIZE, STATE_SIZE) + (
        (weights[:, None] * spread).T @ spread)
    mean[THETA] = _wrap(float(mean[THETA]))
    return mean, 0.5 * (covariance + covariance.T)


BANKS = ('vectorised', 'filters')


class _Bank:
    """
    The change hypotheses: rows ``first .. last - 1`` of arrays kept between steps.

    Row ``i`` is the hypothesis "the slip stepped at ``starts[i]``" (in the ``spans[i]`` seconds
    up to it): its filter state, covariance and log posterior odds against the main filter (prior
    included), oldest first;
    ``fresh[i]`` tells a new change (started from the main filter) from an alternative onset of
    the change the main filter took over (:meth:`SlipEKF._take_over`). Row ``first - 1`` is
    kept free for the main filter, so that the main filter and the hypotheses form one stack
    without copying (:meth:`with_main`).
    """

    def __init__(self, capacity=16):
        self._allocate(capacity)

    def _allocate(self, capacity):
        self.starts = np.zeros(capacity + 1)
        self.states = np.zeros((capacity + 1, STATE_SIZE))
        self.covariances = np.zeros((capacity + 1, STATE_SIZE, STATE_SIZE))
        self.log_odds = np.zeros(capacity + 1)
        self.fresh = np.zeros(capacity + 1, dtype=bool)
        self.spans = np.zeros(capacity + 1)
        self.first = self.last = 1

    def __len__(self):
        return self.last - self.first

    def rows(self):
        """Return the slice of the hypotheses."""
        return slice(self.first, self.last)

    def clear(self):
        """Drop every hypothesis."""
        self.first = self.last = 1

    def drop_older(self, stamp, window):
        """
        Drop the new changes started more than ``window`` before ``stamp``.

        Alternative onsets are dropped at twice that age: they describe the onset of the
        change the main filter took over, which the data keep refining after the new changes
        of that time would have expired.
        """
        first, last = self.first, self.last
        if first == last or stamp - self.starts[first] <= window + 1e-9:
            return                                  # the usual case: the oldest is young
        rows = self.rows()
        limit = np.where(self.fresh[rows], window, ALTERNATIVE_LIFETIME * window) + 1e-9
        keep = stamp - self.starts[rows] <= limit
        if keep.all():
            return
        leading = int(np.argmax(keep))              # the first kept row (0 if none is)
        if leading and keep[leading:].all():
            self.first += leading                   # only the oldest rows expired
        else:
            self.keep(keep)

    def with_main(self, state, covariance=None):
        """Put the main filter in the row before the hypotheses; return the rows of both."""
        self.states[self.first - 1] = state
        if covariance is not None:
            self.covariances[self.first - 1] = covariance
        return slice(self.first - 1, self.last)

    def _arrays(self):
        """Return the per-row arrays."""
        return self.starts, self.states, self.covariances, self.log_odds, self.fresh, self.spans

    def keep(self, mask):
        """Keep the rows where ``mask`` (over the rows) is true, in their order."""
        count = int(np.count_nonzero(mask))
        for array in self._arrays():
            array[self.first:self.first + count] = array[self.rows()][mask]
        self.last = self.first + count
        if not count:
            self.clear()

    def insert(self, start, state, covariance, log_odds, fresh, span=0.0):
        """Add a row; the rows stay ordered by start (``span``: see :meth:`SlipEKF._prior`)."""
        if self.last == len(self.starts):
            count, first = len(self), self.first
            if first > 1:
                for array in self._arrays():
                    array[1:1 + count] = array[first:self.last]
            else:
                old = self._arrays()
                self._allocate(2 * len(self.starts))
                for array, values in zip(self._arrays(), old):
                    array[1:1 + count] = values[first:first + count]
            self.first, self.last = 1, 1 + count
        last = self.last
        if last == self.first or start >= self.starts[last - 1]:
            row = last                              # the usual case: the newest, appended
        else:
            row = self.first + int(np.searchsorted(self.starts[self.rows()], start,
                                                   side='right'))
            for array in self._arrays():
                array[row + 1:last + 1] = array[row:last]
        self.starts[row] = start
        self.states[row] = state
        self.covariances[row] = covariance
        self.log_odds[row] = log_odds
        self.fresh[row] = fresh
        self.spans[row] = span
        self.last += 1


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

    The main filter is a filterpy ``ExtendedKalmanFilter``. The change hypotheses are the same
    filter on other states: ``bank='vectorised'`` (default) predicts and updates all of them in
    one pass of numpy array operations (:func:`transition_batch`, batched gate and Kalman
    update); ``bank='filters'`` runs each through a filterpy filter in turn, the reference the
    vectorised bank is tested against (the same results to rounding, about three times slower
    per step).

    :param params: vehicle geometry (``l_f``, ``l_r`` are used)
    :param settings: tuning
    :param bank: ``'vectorised'`` or ``'filters'``
    :raises ValueError: naming the argument of a wrong type or an unknown ``bank``
    """

    def __init__(self, params: VehicleParams = VehicleParams(),
                 settings: EkfSettings = EkfSettings(), bank: str = 'vectorised'):
        if not isinstance(params, VehicleParams):
            raise ValueError(f'params: expected VehicleParams, got {type(params).__name__}')
        if bank not in BANKS:
            raise ValueError(f'bank: expected one of {", ".join(BANKS)}, got {bank!r}')
        self.params = params
        self.bank = bank
        self._filter = _Filter(params)
        self._engine = _Filter(params)
        self._bank = _Bank()
        self.update_settings(settings)
        self.reset()

    def update_settings(self, settings: EkfSettings):
        """
        Change the tuning; the state, covariance and counts are kept.

        The running new-change hypotheses get the prior of the new ``change_rate`` over the
        time each covers (a new ``change_interval`` applies to the hypotheses started from now
        on); with ``change_rate`` 0 they are dropped, and a switch to the tied slip model ties
        the main filter and restarts the bank.
        """
        if not isinstance(settings, EkfSettings):
            raise ValueError(f'settings: expected EkfSettings, got {type(settings).__name__}')
        previous = getattr(self, 'settings', None)
        self.settings = settings
        self._gate = settings.gate_threshold
        self._density = {frozen: settings.process_density(frozen) for frozen in (False, True)}
        self._filter.R = self._engine.R = settings.measurement_covariance
        self._noise = np.diag(settings.measurement_covariance).copy()
        self._jump = settings.jump_covariance()
        bank = getattr(self, '_bank', None)
        if bank is not None and len(bank):
            if settings.change_rate > 0.0:
                # The prior is in each fresh hypothesis's log odds (a bank runs only while
                # change_rate > 0, so the previous rate was > 0 too): put the new one in.
                fresh = bank.first + np.flatnonzero(bank.fresh[bank.rows()])
                spans = bank.spans[fresh]
                bank.log_odds[fresh] += (self._prior(settings.change_rate, spans)
                                         - self._prior(previous.change_rate, spans))
                self._change_probability = float(self._weights()[1:]
                                                 @ bank.fresh[bank.rows()])
            else:
                self._clear_bank()
                self._change_probability = 0.0
        if settings.slip_model == 'tied' and getattr(self, 'stamp', None) is not None:
            # Switched to the tied model while running: tie the main filter, restart the bank.
            self._tie(self._filter)
            self._clear_bank()

    def reset(self, z=None, stamp=None, alpha=None, beta=None):
        """
        Re-initialise the filter and zero its counts.

        Without ``z`` the next valid measurement initialises the pose. With ``z`` (and
        ``stamp``) the pose is set now. ``alpha``/``beta`` override the initial slip.

        :raises ValueError: ``z`` given without a finite ``stamp``, or not 4 finite values;
            ``alpha`` or ``beta`` not finite or outside (-pi/2, pi/2) (as ``initial_alpha``
            and ``initial_beta``); ``alpha`` and ``beta`` apart in the tied slip model. The
            filter is left as it was.
        """
        initial = (self.settings.initial_alpha if alpha is None else float(alpha),
                   self.settings.initial_beta if beta is None else float(beta))
        for name, value in zip(('alpha', 'beta'), initial):
            if not abs(value) < 0.5 * math.pi:
                raise ValueError(f'{name}: must be finite and lie in (-pi/2, pi/2), got '
                                 f'{value!r}')
        if self.settings.slip_model == 'tied' and initial[0] != initial[1]:
            raise ValueError(f'alpha: must equal beta in the tied slip model, got {initial[0]!r} '
                             f'and {initial[1]!r}')
        if z is not None:
            z = np.asarray(z, dtype=float)
            if z.shape != (MEASUREMENT_SIZE,) or not np.all(np.isfinite(z)):
                raise ValueError(f'z: expected 4 finite values [x, y, theta, gamma], got {z!r}')
            if stamp is None or not math.isfinite(stamp):
                raise ValueError(f'stamp: expected a finite time with z, got {stamp!r}')
        self.rejected = Counter(dict.fromkeys(REJECTION_KINDS, 0))
        self.reinitialised = 0
        self.reacquired = 0
        self.changes = 0
        self.stamp = None
        self._last_accepted = None
        # (re-initialisation stamp, x, P) of the track before a gate-timeout re-initialisation.
        self._held = None
        self._held_nis = math.nan
        self._previous_inputs = None
        self._clear_bank()
        self._change_probability = 0.0
        # Start of the main filter's slip step; read when the main filter becomes an
        # alternative onset, which needs a take-over first (that sets it).
        self._onset = None
        self._initial_slip = initial
        if z is not None:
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
        return len(self._bank)

    def notify_change(self):
        """
        Tell the filter the slip has just changed (e.g. the vehicle entered a mapped wet patch).

        Widens the slip covariance by ``slip_jump_std`` now, as a change hypothesis would, and
        drops the running hypotheses. Nothing happens before the first measurement.
        """
        if not self.initialised:
            return
        self._filter.P[SLIP, SLIP] += self._jump
        self._clear_bank()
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
        stamp, speed, gamma_rate = values
        if not (math.isfinite(stamp) and math.isfinite(speed) and math.isfinite(gamma_rate)
                and all(map(math.isfinite, z.tolist()))):
            names = [name for name, value in zip(('x', 'y', 'theta', 'gamma'), z)
                     if not math.isfinite(value)]
            names += [name for name, value in zip(('stamp', 'speed', 'gamma_rate'), values)
                      if not math.isfinite(value)]
            return self._reject('non_finite', 'non-finite ' + ', '.join(names))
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
        propagated = self._propagate_bank(duration, held, frozen)
        accepted, nis, log_likelihood = self._advance(self._filter, duration, z, held, frozen,
                                                      propagated)
        weights = self._update_hypotheses(duration, z, held, frozen, log_likelihood,
                                          propagated)
        if self._held is not None and self._advance_held(duration, z, held, frozen, accepted):
            return self._estimate(True, frozen, nis=self._held_nis)
        if accepted:
            self._last_accepted = stamp
            return self._estimate(True, frozen, nis=nis, weights=weights)
        if stamp - self._last_accepted > self.settings.gate_timeout:
            before = (stamp, self._filter.x.copy(), self._filter.P.copy())
            self._reinitialise_pose(stamp, z)
            self._held = before
            return self._reject('gate', f'innovation {nis:.3g} > {self._gate:.3g} for longer '
                                'than gate_timeout: pose re-initialised', frozen, nis)
        return self._reject('gate', f'normalised innovation squared {nis:.3g} exceeds '
                            f'{self._gate:.3g}', frozen, nis, weights)

    def _advance(self, filt, duration, z, held, frozen, propagated=None):
        """
        Predict one filter over ``duration`` and fuse ``z`` unless it fails the gate.

        :param propagated: ``(states, F)`` of :func:`transition_batch` whose first row is this
            filter's prediction, or ``None`` to compute it
        :return: ``(accepted, nis, log_likelihood)``: the normalised innovation squared and
            the Gaussian log-likelihood of the innovation (without the constant), with the
            innovation capped at the gate so that one outlier weighs a bounded amount
        """
        speed, gamma_rate = held
        given = None if propagated is None else (propagated[0][0], propagated[1][0])
        filt.propagate((duration, speed, gamma_rate, self.settings.max_substep,
                        self._density[frozen], given))
        innovation = z - filt.x[:MEASUREMENT_SIZE, 0]           # residual(), inlined
        innovation[THETA] = _wrap(float(innovation[THETA]))
        nis, log_determinant = _gate_terms(filt.P, self._noise, innovation)
        log_likelihood = -0.5 * (min(nis, self._gate) + log_determinant)
        if not nis <= self._gate:
            filt.P = 0.5 * (filt.P + filt.P.T)
            return False, nis, log_likelihood
        if frozen:
            self._schmidt_update(filt, innovation, np.linalg.inv(filt.P[:4, :4] + filt.R))
        else:
            filt.fuse(z.reshape(-1, 1))
        self._tie(filt)
        filt.x[THETA, 0] = _wrap(float(filt.x[THETA, 0]))
        filt.P = 0.5 * (filt.P + filt.P.T)
        return True, nis, log_likelihood

    def _advance_held(self, duration, z, held, frozen, main_accepted):
        """
        Predict the track from before a gate-timeout re-initialisation; return to it if it fits.

        The held track is predicted (and fuses ``z`` if ``z`` passes its own gate) for
        ``HELD_LIFETIME`` times ``gate_timeout`` after the re-initialisation, then dropped.
        When the main filter gated ``z`` out and the held track took it, the jump the filter
        was re-initialised to was a glitch that outlasted the timeout: the held track becomes
        the main filter again (the change hypotheses start over). When both took ``z`` the
        tracks agree: the held one is dropped.

        :return: whether the filter returned to the held track
        """
        start, state, covariance = self._held
        engine = self._engine
        engine.x, engine.P = state, covariance
        fits, self._held_nis, _ = self._advance(engine, duration, z, held, frozen)
        if main_accepted and fits or \
                self.stamp - start > HELD_LIFETIME * self.settings.gate_timeout:
            self._held = None
            return False
        if not fits or main_accepted:
            self._held = (start, engine.x.copy(), engine.P.copy())
            return False
        self._filter.x, self._filter.P = engine.x.copy(), engine.P.copy()
        self._held = None
        self._clear_bank()
        self._change_probability = 0.0
        self._last_accepted = self.stamp
        self.reacquired += 1
        return True

    # -- the bank of change hypotheses ---------------------------------------------------------

    def _clear_bank(self):
        self._bank.clear()

    def _propagate_bank(self, duration, held, frozen):
        """
        Drop the expired hypotheses; predict the main filter and the rest in one batch.

        :return: ``(states, F)`` of :func:`transition_batch` for ``[main, hypothesis 1, ...]``,
            or ``None`` when no vectorised bank is running (the main filter then predicts
            alone)
        """
        settings = self.settings
        bank = self._bank
        if frozen or settings.change_rate <= 0.0:
            bank.clear()
            return None
        bank.drop_older(self.stamp, settings.change_window)
        if not len(bank) or self.bank != 'vectorised':
            return None
        rows = bank.with_main(self._filter.x[:, 0])
        speed, gamma_rate = held
        return transition_batch(bank.states[rows], duration, speed, gamma_rate, self.params,
                                settings.max_substep)

    def _update_hypotheses(self, duration, z, held, frozen, main_log_likelihood, propagated):
        """
        Advance the change hypotheses, weigh them, take a change over when probable.

        Hypotheses still fresh after an alternative onset was taken over were started from the
        main filter before it; their log odds are re-referenced all the same. While frozen
        (speed below ``min_speed``) the bank is cleared, the alternative onsets with it.

        :return: the weights of [main filter, hypotheses] (:meth:`_weights`) if the bank
            ends the step as they were computed for, else ``None``
        """
        settings = self.settings
        bank = self._bank
        if frozen or settings.change_rate <= 0.0:
            self._change_probability = 0.0
            return None
        if len(bank):
            if propagated is None:
                log_likelihoods = self._advance_filters(duration, z, held)
            else:
                log_likelihoods = self._update_bank(duration, z, propagated[0][1:],
                                                    propagated[1][1:])
            log_likelihoods -= main_log_likelihood
            bank.log_odds[bank.rows()] += log_likelihoods
        weights = self._weights()
        fresh = bank.fresh[bank.rows()]
        new_change = weights[1:] @ fresh
        # A new change, or an alternative onset more probable than the main filter's.
        if new_change >= settings.change_probability:
            weights = self._take_over(weights, np.flatnonzero(fresh))
            new_change = weights[1:] @ bank.fresh[bank.rows()]
        elif len(bank) and (weights[1:] * ~fresh).max() > weights[0]:
            weights = self._take_over(weights, np.flatnonzero(~fresh))
            new_change = weights[1:] @ bank.fresh[bank.rows()]
        self._change_probability = float(new_change)
        if not len(bank) or (
                self.stamp - bank.starts[bank.last - 1] >= settings.change_interval - 1e-9):
            covariance = self._filter.P.copy()
            covariance[SLIP, SLIP] += self._jump
            # The onsets since the newest hypothesis (change_interval or one measurement
            # interval, whichever is longer, when the bank starts afresh).
            span = self.stamp - bank.starts[bank.last - 1] if len(bank) else \
                max(settings.change_interval, duration)
            bank.insert(self.stamp, self._filter.x[:, 0], covariance,
                        float(self._prior(settings.change_rate, span)), True, span)
            return None
        return weights

    @staticmethod
    def _prior(rate, span):
        """
        Return the log prior odds of a step in ``span`` seconds at ``rate`` steps/s.

        Against "no step" over the window, a step in the span alone has the odds
        ``(1 - exp(-rate span)) / exp(-rate span) = exp(rate span) - 1`` (Poisson), about
        ``rate span`` for a short span. A hypothesis covers the onsets since the previous one,
        so its prior follows the time between them, whatever the measurement rate.
        """
        return np.log(np.expm1(rate * np.asarray(span, dtype=float)))

    def _take_over(self, weights, candidates):
        """
        Make the most probable of the ``candidates`` (bank row offsets) the main filter.

        A fresh hypothesis is taken over when a new change is probable (``change_probability``):
        the main filter's "no change" and the alternative onsets of the previous change are
        dropped, the other fresh hypotheses stay as alternative onsets of this change. An
        alternative onset is taken over when it is more probable than the main filter's; the
        main filter then becomes an alternative itself. The log odds are re-referenced to the
        new main filter either way. Keeping the alternatives (instead of collapsing the
        mixture into one Gaussian) keeps what the data say about the onset: the estimate
        converges as a filter told the onset would.

        :return: the weights of [new main filter, remaining hypotheses]
        """
        bank = self._bank
        offset = candidates[int(np.argmax(weights[1:][candidates]))]
        best = bank.first + offset
        new_change = bool(bank.fresh[best])
        main = (self._onset, self._filter.x[:, 0].copy(), self._filter.P.copy())
        self._onset = float(bank.starts[best])
        self._filter.x = bank.states[best].reshape(-1, 1).copy()
        self._filter.x[THETA, 0] = _wrap(float(self._filter.x[THETA, 0]))
        self._filter.P = bank.covariances[best].copy()
        self._tie(self._filter)
        rows = bank.rows()
        log_odds = bank.log_odds[best]
        bank.log_odds[rows] -= log_odds
        keep = np.ones(len(bank), dtype=bool)
        keep[offset] = False
        if new_change:
            self.changes += 1
            keep &= bank.fresh[rows]
            bank.keep(keep)
            bank.fresh[bank.rows()] = False
        else:
            bank.keep(keep)
            if self.stamp - main[0] <= ALTERNATIVE_LIFETIME * self.settings.change_window:
                # The old main filter stays as an alternative onset while one would.
                bank.insert(main[0], main[1], main[2], -log_odds, False)
        return self._weights()

    def _advance_filters(self, duration, z, held):
        """Advance each hypothesis through the filterpy engine (the reference bank)."""
        engine = self._engine
        bank = self._bank
        log_likelihoods = np.empty(len(bank))
        for index, row in enumerate(range(bank.first, bank.last)):
            engine.x = bank.states[row].reshape(-1, 1).copy()
            engine.P = bank.covariances[row].copy()
            _, _, log_likelihoods[index] = self._advance(engine, duration, z, held, False)
            bank.states[row] = engine.x[:, 0]
            bank.covariances[row] = engine.P
        return log_likelihoods

    def _update_bank(self, duration, z, states, jacobians):
        """
        Finish the prediction of every hypothesis and fuse ``z``: :meth:`_advance`, batched.

        ``P = F (P + Q_c dt / 2) F' + Q_c dt / 2`` (the trapezoidal ``Q_d``), then with
        ``S = H P H' + R`` the normalised innovation squared, the gate and the log-likelihood,
        and for the accepted hypotheses ``K = P H' S^-1``, ``x += K y``, ``P -= K H P``
        (symmetrised). The headings are not wrapped (only the innovations are): the mixture
        unwraps them.

        :param states: the predicted states ``(K, 6)`` (:func:`transition_batch`)
        :param jacobians: their ``F`` ``(K, 6, 6)``
        :return: the log-likelihood of each hypothesis's innovation, as :meth:`_advance`'s
        """
        bank = self._bank
        rows = bank.rows()
        noise = (0.5 * duration) * self._density[False]
        covariances = jacobians @ (bank.covariances[rows] + noise) @ jacobians.transpose(0, 2, 1)
        covariances += noise
        innovations = z - states[:, :MEASUREMENT_SIZE]
        innovations[:, THETA] = _wrap_array(innovations[:, THETA])
        innovation_covariances = covariances[:, :MEASUREMENT_SIZE, :MEASUREMENT_SIZE] + \
            self._filter.R
        inverses = np.linalg.inv(innovation_covariances)
        projected = covariances[:, :MEASUREMENT_SIZE, :]                  # H P
        transposed_gains = inverses @ projected                           # K' (K, 4, 6)
        rows_of_innovations = innovations[:, None, :]
        nis = (rows_of_innovations @ inverses @ innovations[:, :, None])[:, 0, 0]
        log_likelihoods = -0.5 * (np.minimum(nis, self._gate)
                                  + np.log(np.linalg.det(innovation_covariances)))
        accepted = nis <= self._gate
        if accepted.all():
            states += (rows_of_innovations @ transposed_gains)[:, 0]
            covariances -= transposed_gains.transpose(0, 2, 1) @ projected
        elif accepted.any():
            states = np.where(accepted[:, None],
                              states + (rows_of_innovations @ transposed_gains)[:, 0], states)
            covariances = np.where(accepted[:, None, None], covariances - transposed_gains.
                                   transpose(0, 2, 1) @ projected, covariances)
        if self.settings.slip_model == 'tied':
            _tie_rows(states, covariances, accepted)
        bank.states[rows] = states
        target = bank.covariances[rows]
        np.add(covariances, covariances.transpose(0, 2, 1), out=target)
        target *= 0.5
        return log_likelihoods

    def _weights(self):
        """Posterior weights of [no change, hypothesis 1, ...]."""
        bank = self._bank
        weights = np.empty(len(bank) + 1)
        weights[0] = 0.0
        weights[1:] = bank.log_odds[bank.rows()]
        weights -= weights.max()
        np.exp(weights, out=weights)
        weights /= weights.sum()
        return weights

    def _mixture(self, weights, mean_weights=None):
        bank = self._bank
        rows = bank.with_main(self._filter.x[:, 0], self._filter.P)
        return _mixture(weights, bank.states[rows].copy(), bank.covariances[rows], mean_weights)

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
        _tie_rows(filt.x.T, filt.P[None], np.ones(1, dtype=bool))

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
        self._held = None
        self._clear_bank()
        self._change_probability = 0.0

    def _estimate(self, accepted, frozen, reason='', nis=math.nan, weights=None):
        """Return the estimate; ``weights``: the bank's current :meth:`_weights`, if known."""
        if len(self._bank):
            # The mean of the more probable of "a new change" and "no new change" (module
            # docstring); the covariance of the whole mixture about it.
            if weights is None:
                weights = self._weights()
            fresh = weights[1:] * self._bank.fresh[self._bank.rows()]
            new_change = float(fresh.sum())
            decided = np.zeros(len(weights))
            if new_change >= 0.5:
                decided[1:] = fresh / new_change
            else:
                decided[0] = weights[0]
                decided[1:] = weights[1:] - fresh
                decided /= 1.0 - new_change
            state, covariance = self._mixture(weights, decided)
        else:
            state, covariance = self.x, self.P
        return SlipEstimate(
            stamp=self.stamp, alpha=float(state[ALPHA]), beta=float(state[BETA]),
            covariance=covariance[SLIP, SLIP].copy(), state=state, state_covariance=covariance,
            accepted=accepted, frozen=frozen, reason=reason, nis=nis,
            rejected=dict(self.rejected), reinitialised=self.reinitialised,
            reacquired=self.reacquired,
            change_probability=self._change_probability, changes=self.changes)

    def _reject(self, kind, reason, frozen=False, nis=math.nan, weights=None):
        """Count a rejection; return the estimate as it stands (``None`` before the first)."""
        self.rejected[kind] += 1
        if not self.initialised:
            return None
        return self._estimate(False, frozen, f'{kind}: {reason}', nis, weights)


def _tie_rows(states, covariances, rows):
    """
    Keep ``alpha = beta`` and their covariance rows equal in the selected rows (in place).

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
