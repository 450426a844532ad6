"""
One constrained MPC of the error model on OSQP or DAQP (Nayl et al., MED 2012, §III, eq. 22).

Decision ``z = [u_0..u_{Nc-1}, eps_d, eps_h, eps_c]``: the articulation rates of the control
horizon (the last one held up to ``N_p``) and one slack per error bound. Cost (eq. 22 with
``N_w = 1``; its input set-point sum runs over the ``N_p`` inputs that act within the horizon,
``n = 0..N_p-1``, where the paper writes ``n = N_w..N_p``):

``J = sum_{n=1}^{Np} (y_n - r_n)' Q (y_n - r_n) + sum_{n=0}^{Nc-1} R du_n^2
+ sum_{n=0}^{Np-1} N (u_n - s_n)^2 + sum_j (rho_2 eps_j^2 + rho_1 eps_j)``

with ``y = [e_d, e_h, e_c]``, ``du_0 = u_0 - u_prev`` (the step from the last applied input) and
the set-points ``r``, ``s`` of :class:`lhd_smpc.prediction.ErrorModel`. Constraints: the rate
bound ``|u_n| <= u_max``; the articulation bound ``gamma_min <= gamma_n <= gamma_max`` for
``n = 1..Np`` (hard; where the measured ``gamma_0`` lies so far out that the bound is out of
reach, it is moved to the nearest reachable value, so the QP stays feasible); the error bounds
``|y_n| <= e_max + eps`` (soft, ``eps >= 0``), so the QP is always feasible.

The QP is condensed and set up once; each step updates only ``q``, ``l`` and ``u`` and
warm-starts (OSQP: from the shifted previous solution; DAQP, a dense dual active-set solver:
from the last active set). ``q``, ``l``, ``u`` and the free response are linear in the step's
data (``x_0``, the curvature jumps, the drift, the set-points, ``u_prev``), so one precomputed
matrix gives them all in one product. The matrices are rebuilt only when the speed moves by more
than ``speed_tolerance`` from the one they were built for, and then for the nearest multiple of
``speed_tolerance`` (at most half of it off): each such build is kept (:data:`SPEED_BUILDS`), so
a vehicle that speeds up, slows down, stops and reverses sets up each QP once and then only
switches between them. :meth:`Mpc.prepare` sets up the grid within ``speed_range`` ahead (the
switching_mpc node does it when it configures), so even the first pass over a speed profile
only switches. A switch starts the new build's OSQP solver from the primal and the dual of the
last solve (the constraint rows mean the same at every speed): a problem never solved would
otherwise start from a zero dual and take hundreds of iterations.

Any speed is valid, negative and zero included: at ``v = 0`` the model keeps ``de_h/dt = g u``
and ``de_c/dt = k u`` (eq. 14 with ``v = 0``: the articulation still turns the front body) while
``e_d`` cannot change, so a stopped vehicle holds its lateral error and steers its heading and
articulation error to zero; nothing divides by the speed.

Constraint rows, in the order DAQP takes them (simple bounds first): the rate bounds, the
slacks ``eps >= 0``, the articulation bounds, ``y_n - eps <= e_max`` and ``y_n + eps >= -e_max``.
Both solvers get the same QP, the soft error bounds as the explicit slacks above.
"""

from dataclasses import dataclass, field
import math
import time
from typing import Tuple

from lhd_smpc import prediction, vehicle
from lhd_smpc.validation import (finite_number, MAX_ARTICULATION, MAX_CURVATURE,
                                 MAX_LATERAL_ERROR, MAX_SLIP_ESTIMATE, MAX_SPEED, plausible)
import numpy as np
import osqp
from scipy import sparse

OSQP_INFINITY = 1e30
SOLVERS = ('osqp', 'daqp')
ACCEPTED_STATUS = int(osqp.SolverStatus.OSQP_SOLVED)
INACCURATE_STATUS = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
# The status of a step whose data OSQP refused (update_data_vec's exit flag).
REFUSED_STATUS = 'data refused'
# DAQP's exit flags, in the words OSQP uses where they mean the same.
DAQP_STATUS = {1: 'solved', 2: 'solved (soft constraints violated)', -1: 'primal infeasible',
               -2: 'cycling', -3: 'unbounded', -4: 'maximum iterations reached',
               -5: 'non convex', -6: 'overdetermined initial active set'}
# The most QP builds, one per speed, kept for reuse.
SPEED_BUILDS = 128
# A heading error as tracking_error publishes it: wrapped to (-pi, pi].
_WRAPPED = math.pi + 1e-9


@dataclass(frozen=True)
class MpcSettings:
    """
    Tuning of one MPC (paper §IV defaults for the horizons, period and bounds).

    :param model: ``'slip_aware'`` (default) or ``'paper'`` (eqs. 20-21 as printed)
    :param error_definition: heading error the inputs carry, ``'slip_aware'`` (course) or
        ``'paper'`` (body); must match the tracking_error node
    :param prediction_horizon: ``N_p`` [steps]
    :param control_horizon: ``N_c`` [steps], ``1 <= N_c <= N_p``
    :param control_period: ``T_s`` [s]
    :param q_weights: output weights ``Q`` of ``[e_d, e_h, e_c]`` [1/m^2, 1/rad^2, m^2]
    :param r_weight: input-rate weight ``R`` on ``du`` [s^2/rad^2]
    :param n_weight: input weight ``N`` on ``u - s`` [s^2/rad^2]
    :param error_bounds: soft bounds ``|e_d|, |e_h|, |e_c| <=`` [m, rad, 1/m]
    :param slack_weight: quadratic slack penalty ``rho_2``
    :param slack_linear_weight: linear slack penalty ``rho_1``
    :param linearization_curvature: ``kappa_l`` of the slip-aware model [1/m]
    :param speed_tolerance: speed change that rebuilds the matrices [m/s]
    :param speed_range: ``(lowest, highest)`` speed whose QPs :meth:`Mpc.prepare` sets up ahead,
        on the ``speed_tolerance`` grid [m/s]; at most :data:`SPEED_BUILDS` speeds
    :param solver: ``'daqp'`` (default: dense dual active set, the PyPI package daqp; faster
        than OSQP on this QP of 8 variables, to its exact optimum) or ``'osqp'`` (ADMM)
    :param solver_tolerance: OSQP ``eps_abs`` and ``eps_rel``; DAQP's primal tolerance
    :param max_iterations: iteration limit of the solver
    :param inaccurate_tolerance: a 'solved inaccurate' result is used when its primal and dual
        residuals are below this; otherwise the fallback applies
    :param actuator_time_constant: lag ``tau`` of the articulation actuator the prediction
        model carries as a state [s]; 0: the paper's ideal actuator
    :param actuator_delay: dead time ``d`` from the command to the actuator [s]; the
        controller predicts the state through it (:class:`lhd_smpc.switching.SwitchingController`)
    :param actuator_identification: the switching controller replaces the two above by the
        values it identifies online (:mod:`lhd_smpc.identification`) once it has them
    :raises ValueError: naming the field
    """

    model: str = 'slip_aware'
    error_definition: str = 'slip_aware'
    prediction_horizon: int = 10
    control_horizon: int = 5
    control_period: float = 0.2
    q_weights: Tuple[float, float, float] = (10.0, 10.0, 1.0)
    r_weight: float = 1.0
    n_weight: float = 0.1
    error_bounds: Tuple[float, float, float] = (0.2, 0.2, 0.2)
    slack_weight: float = 1000.0
    slack_linear_weight: float = 100.0
    linearization_curvature: float = 0.0
    speed_tolerance: float = 0.1
    speed_range: Tuple[float, float] = (-3.0, 3.0)
    solver: str = 'daqp'
    solver_tolerance: float = 1e-6
    max_iterations: int = 4000
    inaccurate_tolerance: float = 1e-3
    actuator_time_constant: float = 0.0
    actuator_delay: float = 0.0
    actuator_identification: bool = True

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise ValueError(f'solver: expected one of {SOLVERS}, got {self.solver!r}')
        if self.model not in prediction.MODELS:
            raise ValueError(f'model: expected one of {prediction.MODELS}, got {self.model!r}')
        if self.error_definition not in prediction.ERROR_DEFINITIONS:
            raise ValueError(f'error_definition: expected one of '
                             f'{prediction.ERROR_DEFINITIONS}, got {self.error_definition!r}')
        for name in ('prediction_horizon', 'control_horizon', 'max_iterations'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name}: expected an integer >= 1, got {value!r}')
        if self.control_horizon > self.prediction_horizon:
            raise ValueError(f'control_horizon: must be <= prediction_horizon, got '
                             f'{self.control_horizon} > {self.prediction_horizon}')
        finite_number('control_period', self.control_period, 0.0, strict=True)
        for name in ('q_weights', 'error_bounds'):
            values = tuple(getattr(self, name))
            if len(values) != prediction.OUTPUT_SIZE:
                raise ValueError(f'{name}: expected 3 values [e_d, e_h, e_c], got {values!r}')
            for index, value in enumerate(values):
                finite_number(f'{name}[{index}]', value, 0.0, strict=(name == 'error_bounds'))
            object.__setattr__(self, name, tuple(float(v) for v in values))
        for name in ('r_weight', 'n_weight', 'slack_weight', 'slack_linear_weight',
                     'speed_tolerance', 'inaccurate_tolerance'):
            finite_number(name, getattr(self, name), 0.0)
        if self.r_weight + self.n_weight <= 0.0 and not any(self.q_weights):
            raise ValueError('q_weights, r_weight, n_weight: all zero, the cost is empty')
        finite_number('slack_weight', self.slack_weight, 0.0, strict=True)
        finite_number('solver_tolerance', self.solver_tolerance, 0.0, strict=True)
        finite_number('linearization_curvature', self.linearization_curvature)
        speeds = tuple(self.speed_range)
        if len(speeds) != 2:
            raise ValueError(f'speed_range: expected (lowest, highest), got {speeds!r}')
        for index, value in enumerate(speeds):
            finite_number(f'speed_range[{index}]', value)
        if speeds[0] > speeds[1]:
            raise ValueError(f'speed_range: lowest {speeds[0]!r} above highest {speeds[1]!r}')
        count = len(self.grid_speeds())
        if count > SPEED_BUILDS:
            raise ValueError(f'speed_range, speed_tolerance: {count} speeds on the grid, more '
                             f'than the {SPEED_BUILDS} builds kept')

    def grid_speed(self, speed):
        """Return the speed on the ``speed_tolerance`` grid nearest ``speed`` (it, if 0)."""
        tolerance = self.speed_tolerance
        return round(speed / tolerance) * tolerance if tolerance > 0.0 else float(speed)

    def grid_speeds(self):
        """Return the grid speeds within ``speed_range`` (none when ``speed_tolerance`` is 0)."""
        tolerance = self.speed_tolerance
        if tolerance <= 0.0:
            return ()
        low, high = self.speed_range
        return tuple(k * tolerance for k in range(math.ceil(low / tolerance - 1e-9),
                                                  math.floor(high / tolerance + 1e-9) + 1))
        for name in ('actuator_time_constant', 'actuator_delay'):
            finite_number(name, getattr(self, name), 0.0)
        if not isinstance(self.actuator_identification, bool):
            raise ValueError(f'actuator_identification: expected a bool, got '
                             f'{self.actuator_identification!r}')


@dataclass
class MpcSolution:
    """
    Outcome of one MPC step.

    :param u: articulation rate to apply now [rad/s], always finite and within the bounds
    :param plan: ``u_0..u_{Nc-1}`` [rad/s]
    :param predicted: predicted ``[e_d, e_h, e_c]`` at ``k = 0..N_p`` (N_p + 1, 3)
    :param predicted_gamma: predicted ``gamma`` at ``k = 0..N_p`` [rad]
    :param status: solver status text (``'solved'`` when accepted)
    :param status_val: solver status value (OSQP's, or DAQP's exit flag)
    :param iterations: solver iterations
    :param solve_time: wall time of update, solve and extraction [s]
    :param slack: slack used per error bound ``[e_d, e_h, e_c]``
    :param saturated: the first input sits on the rate bound or leads to an articulation bound
    :param fallback: ``''`` (the QP solution), ``'shifted_plan'`` or ``'zero'``
    """

    u: float
    plan: np.ndarray
    predicted: np.ndarray
    predicted_gamma: np.ndarray
    status: str
    status_val: int
    iterations: int
    solve_time: float
    slack: np.ndarray = field(default_factory=lambda: np.zeros(3))
    saturated: bool = False
    fallback: str = ''


def step_inputs(errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev,
                prediction_horizon):
    """
    Check the inputs of one MPC step and return them as numbers and arrays.

    The result is ``(errors (3,), gamma, speed, preview (N_p,), alpha_hat, beta_hat,
    u_prev)``. Each must be finite and plausible (:mod:`lhd_smpc.validation`): a finite but
    absurd value would make OSQP refuse the data or run out of iterations.

    :raises ValueError: naming the argument
    """
    # The checks on Python floats: faster than numpy's on a few values. All at once first (a
    # NaN fails every comparison); only a failure goes through the checks that name it.
    errors = np.asarray(errors, dtype=float)
    preview = np.asarray(curvature_preview, dtype=float)
    if errors.shape == (3,) and preview.shape == (prediction_horizon,):
        e_d, e_h, e_c = errors.tolist()
        values = preview.tolist()
        scalars = (float(gamma), float(speed), float(alpha_hat), float(beta_hat),
                   float(u_prev))
        if (abs(e_d) <= MAX_LATERAL_ERROR and abs(e_h) <= _WRAPPED and abs(e_c) <= MAX_CURVATURE
                and abs(scalars[0]) <= MAX_ARTICULATION and abs(scalars[1]) <= MAX_SPEED
                and abs(scalars[2]) <= MAX_SLIP_ESTIMATE
                and abs(scalars[3]) <= MAX_SLIP_ESTIMATE and abs(scalars[4]) < math.inf
                and all(map(math.isfinite, values)) and max(map(abs, values)) <= MAX_CURVATURE):
            return (errors,) + scalars[:2] + (preview,) + scalars[2:]
    if errors.shape != (3,):
        raise ValueError(f'errors: expected 3 values [e_d, e_h, e_c], got shape {errors.shape}')
    try:
        for name, value, limit in zip(('e_d', 'e_h', 'e_c'), errors.tolist(),
                                      (MAX_LATERAL_ERROR, _WRAPPED, MAX_CURVATURE)):
            plausible(name, value, limit)
    except ValueError as error:
        raise ValueError(f'errors: {error}') from None
    if preview.shape != (prediction_horizon,):
        raise ValueError(f'curvature_preview: expected {prediction_horizon} values (N_p), got '
                         f'shape {preview.shape}')
    values = preview.tolist()
    if not all(map(math.isfinite, values)) or max(map(abs, values)) > MAX_CURVATURE:
        raise ValueError(f'curvature_preview: expected finite values within +-{MAX_CURVATURE:g} '
                         f'1/m, got {values}')
    return (errors, plausible('gamma', gamma, MAX_ARTICULATION),
            plausible('speed', speed, MAX_SPEED), preview,
            plausible('alpha_hat', alpha_hat, MAX_SLIP_ESTIMATE),
            plausible('beta_hat', beta_hat, MAX_SLIP_ESTIMATE),
            plausible('u_prev', u_prev, math.inf))


class Mpc:
    """
    The condensed MPC of one mode, on one OSQP or DAQP problem that is set up once.

    :param settings: :class:`MpcSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (bounds, lengths, nominal speed)
    :param alpha: the mode's nominal rear slip [rad]
    :param beta: the mode's nominal front slip [rad]
    :param fast: OSQP: call its extension object directly in the hot path (same solver, less
        Python overhead); ``False`` uses only the public ``osqp.OSQP`` methods
    :raises ValueError: ``solver='daqp'`` while the daqp package is not installed
    """

    def __init__(self, settings=None, params=None, alpha=0.0, beta=0.0, fast=True):
        self._fast = fast
        self.settings = settings if settings is not None else MpcSettings()
        self.params = params if params is not None else vehicle.VehicleParams()
        self.alpha = float(alpha)
        self.beta = float(beta)
        self._plan = None
        self._failures = 0
        self._z = None
        self._dual = None  # after a switch of builds: the last build's dual, to start from
        self._public_dual = None  # fast=False: the dual of the last solve
        before = set(vars(self))
        self._build(self.params.speed)
        self._build_names = tuple(sorted(set(vars(self)) - before))
        self._builds = {self.speed: self._snapshot()}

    # -- construction ------------------------------------------------------------------------

    def _build(self, speed):
        s = self.settings
        n_p, n_c = s.prediction_horizon, s.control_horizon
        self.model = prediction.ErrorModel(
            s.model, speed, self.alpha, self.beta, s.control_period, n_p, n_c, self.params,
            s.error_definition, s.linearization_curvature, s.actuator_time_constant)
        self.speed = float(speed)
        cond = self.model.condensed
        n_x = self._n_x = self.model.state_size
        n_y = prediction.OUTPUT_SIZE
        outputs = np.zeros((n_p * n_y, n_p * n_x))
        for k in range(n_p):
            outputs[n_y * k:n_y * k + n_y, n_x * k:n_x * k + n_y] = np.eye(n_y)
        gammas = np.zeros((n_p, n_p * n_x))
        gammas[np.arange(n_p), n_x * np.arange(n_p) + prediction.GAMMA] = 1.0
        f = outputs @ cond.gamma                                  # (3 N_p, N_c)
        q_bar = np.kron(np.eye(n_p), np.diag(s.q_weights))
        diff = np.eye(n_c) - np.eye(n_c, k=-1)
        mapping = prediction.input_map(n_p, n_c)
        hessian = 2.0 * (f.T @ q_bar @ f + s.r_weight * diff.T @ diff
                         + s.n_weight * mapping.T @ mapping)
        n_z = n_c + n_y
        p = np.zeros((n_z, n_z))
        p[:n_c, :n_c] = hessian
        p[n_c:, n_c:] = 2.0 * s.slack_weight * np.eye(n_y)
        # Constraints: rate bounds, slack >= 0, articulation bounds, soft error bounds.
        g = gammas @ cond.gamma                                   # (N_p, N_c)
        slack_columns = np.kron(np.ones((n_p, 1)), np.eye(n_y))
        a = np.vstack((np.eye(n_z), np.hstack((g, np.zeros((n_p, n_y)))),
                       np.hstack((f, -slack_columns)), np.hstack((f, slack_columns))))
        m = a.shape[0]
        self._rows = {'rate': slice(0, n_c), 'slack': slice(n_c, n_z),
                      'gamma': slice(n_z, n_z + n_p),
                      'upper': slice(n_z + n_p, n_z + (1 + n_y) * n_p),
                      'lower': slice(n_z + (1 + n_y) * n_p, m)}
        self._step_map(f, q_bar, diff, mapping, outputs, gammas, n_z, m)
        self._reach = s.control_period * self.params.gamma_rate_max * np.arange(1, n_p + 1)
        self._first_reach = float(self._reach[0])
        self._f = f
        self._g = g
        self._mapping = mapping
        self._hessian = p
        self._constraints = a
        # The predicted states x_0..x_Np of a plan: x_0 and the free response plus this.
        self._plan_states = np.vstack((np.zeros((n_x, n_c)), cond.gamma))
        self._daqp = self._raw = self._solver = None
        if s.solver == 'daqp':
            self._setup_daqp()
            return
        lower, upper = self._bounds_at_rest()
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.triu(sparse.csc_matrix(p), format='csc'), self._q_rest,
                           sparse.csc_matrix(a), lower, upper, verbose=False,
                           polishing=False, warm_starting=True, eps_abs=s.solver_tolerance,
                           eps_rel=s.solver_tolerance, max_iter=s.max_iterations,
                           check_termination=5)
        raw = getattr(self._solver, '_solver', None)
        fast = self._fast and all(hasattr(raw, name) for name in (
            'update_data_vec', 'warm_start', 'solve', 'info', 'solution'))
        self._raw = raw if fast else None

    def _step_map(self, f, q_bar, diff, mapping, outputs, gammas, n_z, m):
        """
        Build the matrix that maps the step's data ``theta`` to ``[q, l, u, x_0..x_Np]``.

        ``theta = [x_0, jumps (N_p - 1), v beta_hat, beta_hat, s_0..s_{Np-2}, u_prev, 1]``
        (``x_0`` of 4 states, 5 with a lag) with the curvature jumps ``kappa_k+1 - kappa_k`` of
        the preview; the drift, the jumps and the set-points have zero columns where the model
        has no such term
        (:meth:`lhd_smpc.prediction.ErrorModel.step_terms` gives the same terms one by one).
        """
        s, model = self.settings, self.model
        cond = model.condensed
        n_p, n_c = s.prediction_horizon, s.control_horizon
        n_x, n_y = self._n_x, prediction.OUTPUT_SIZE
        jumps = slice(n_x, n_x + n_p - 1)
        drift, ref = n_x + n_p - 1, n_x + n_p
        setpoints = slice(n_x + n_p + 1, n_x + 2 * n_p)
        u_prev, one = n_x + 2 * n_p, n_x + 2 * n_p + 1
        n_theta = one + 1
        # The stacked affine terms c_0..c_{Np-1} of theta (prediction.ErrorModel.step_terms).
        affine = np.zeros((n_p * n_x, n_theta))
        slip_aware = s.model == 'slip_aware'
        if slip_aware:
            steps = np.arange(n_p - 1)
            affine[n_x * steps + prediction.E_C, jumps.start + steps] = -1.0
            if s.error_definition == 'paper':
                affine[:, drift] = np.tile(model.e_d[:, prediction.E_D], n_p)
        free = np.zeros((n_p * n_x, n_theta))
        free[:, :n_x] = cond.phi
        free += cond.lam @ affine
        out = outputs @ free                                      # (3 N_p, n_theta)
        self._h_free = 2.0 * f.T @ q_bar
        linear = self._h_free @ out
        if slip_aware and s.error_definition == 'paper':
            # r = [0, -beta_hat, 0]: the output minus r adds beta_hat to every e_h.
            linear[:, ref] = self._h_free @ np.tile(np.eye(n_y)[prediction.E_H], n_p)
        linear[:, u_prev] = -2.0 * s.r_weight * diff.T[:, 0]
        if slip_aware:
            linear[:, setpoints] = -2.0 * s.n_weight * mapping.T[:, :n_p - 1]
        gamma_free = gammas @ free
        rows = self._rows
        step = np.zeros((n_z + 2 * m + (n_p + 1) * n_x, n_theta))
        q, lower, upper = step[:n_z], step[n_z:n_z + m], step[n_z + m:n_z + 2 * m]
        q[:n_c] = linear
        q[n_c:, one] = s.slack_linear_weight
        u_max = self.params.gamma_rate_max
        lower[rows['rate'], one], upper[rows['rate'], one] = -u_max, u_max
        upper[rows['slack'], one] = OSQP_INFINITY
        lower[rows['gamma']] = -gamma_free
        upper[rows['gamma']] = -gamma_free
        lower[rows['gamma'], one] += self.params.gamma_min
        upper[rows['gamma'], one] += self.params.gamma_max
        bounds = np.tile(np.asarray(s.error_bounds), n_p)
        upper[rows['upper']] = -out
        upper[rows['upper'], one] += bounds
        lower[rows['upper'], one] = -OSQP_INFINITY
        lower[rows['lower']] = -out
        lower[rows['lower'], one] -= bounds
        upper[rows['lower'], one] = OSQP_INFINITY
        states = step[n_z + 2 * m:]
        states[:n_x, :n_x] = np.eye(n_x)
        states[n_x:] = free
        self._step = step
        self._theta_size = n_theta
        self._slices = (slice(0, n_z), slice(n_z, n_z + m), slice(n_z + m, n_z + 2 * m),
                        slice(n_z + 2 * m, None))
        self._slip_aware = slip_aware
        self._drift = slip_aware and s.error_definition == 'paper'

    def _bounds_at_rest(self):
        """Return ``(l, u)`` of the zero step data, to set a solver up with."""
        theta = np.zeros(self._theta_size)
        theta[-1] = 1.0
        values = self._step @ theta
        q, lower, upper, _ = (values[part] for part in self._slices)
        self._q_rest = q.copy()
        return lower.copy(), upper.copy()

    def _setup_daqp(self):
        try:
            import daqp
        except ImportError:
            raise ValueError("solver: 'daqp' needs the Python package daqp "
                             '(pip install daqp), which is not installed') from None
        lower, upper = self._bounds_at_rest()
        n_z = self._hessian.shape[0]
        solver = daqp.Model()
        flag, _ = solver.setup(self._hessian, self._q_rest,
                               np.ascontiguousarray(self._constraints[n_z:]), upper, lower)
        if flag < 0:
            raise ValueError(f'solver: DAQP refused the QP of this mode (exit flag {flag})')
        solver.settings = {'primal_tol': self.settings.solver_tolerance,
                           'iter_limit': self.settings.max_iterations}
        self._daqp = solver

    # -- the QP of one step --------------------------------------------------------------------

    def qp(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev):
        """
        Return the QP of this step as dense arrays ``(P, q, A, l, u)``.

        OSQP's form: minimise ``z' P z / 2 + q' z`` subject to ``l <= A z <= u``. Used by
        :meth:`solve` and by tests that check the solution against an independent solver.

        :raises ValueError: naming a non-finite, implausible or wrongly shaped argument
            (:func:`step_inputs`)
        """
        q, lower, upper, _ = self._qp(*step_inputs(errors, gamma, speed, curvature_preview,
                                                   alpha_hat, beta_hat, u_prev,
                                                   self.settings.prediction_horizon))
        return self._hessian, q.copy(), self._constraints, lower.copy(), upper.copy()

    def _qp(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev,
            x0=None):
        """
        Return ``(q, l, u, x_0..x_Np free)`` of inputs that :func:`step_inputs` has checked.

        ``x0``: the initial state when it is not ``[errors, gamma]`` (a lag's rate, or a state
        predicted through the dead time); its ``gamma`` is then the one the bounds act on.
        Views of one array, valid until the next step.
        """
        self._maybe_rebuild(speed)
        values = curvature_preview.tolist()
        if x0 is None:
            theta = self.model.initial_state(errors, gamma).tolist()
        else:
            theta = [float(value) for value in x0]
            gamma = theta[prediction.GAMMA]
        if self._slip_aware:
            jumps = [b - a for a, b in zip(values, values[1:])]
            theta += jumps
            theta += (speed * beta_hat, beta_hat)
            if any(jumps):
                gamma_star = vehicle.steady_articulation_closed_form(
                    curvature_preview, alpha_hat, beta_hat, self.params).tolist()
                period = self.settings.control_period
                theta += [(b - a) / period for a, b in zip(gamma_star, gamma_star[1:])]
            else:
                theta += [0.0] * len(jumps)
        else:
            theta += [0.0] * (2 * len(values))
        theta += (u_prev, 1.0)
        result = self._step @ np.array(theta)
        parts = self._slices
        q, lower, upper, states = result[parts[0]], result[parts[1]], result[parts[2]], \
            result[parts[3]]
        # The hard articulation bound, moved to the nearest reachable value when out of reach.
        params = self.params
        reach = self._first_reach
        if not params.gamma_min - reach < gamma < params.gamma_max + reach:
            rows = self._rows['gamma']
            gamma_free = states[self._n_x + prediction.GAMMA::self._n_x]
            lower[rows] = np.minimum(params.gamma_min, gamma + self._reach) - gamma_free
            upper[rows] = np.maximum(params.gamma_max, gamma - self._reach) - gamma_free
        return q, lower, upper, states

    def _snapshot(self):
        return {name: getattr(self, name) for name in self._build_names}

    def _switch_to(self, key):
        """Make the build for ``key`` (a grid speed) the current one, setting it up if new."""
        built = self._builds.get(key)
        if built is None:
            self._build(key)
            if len(self._builds) >= SPEED_BUILDS:
                self._builds.pop(next(iter(self._builds)))
            self._builds[key] = self._snapshot()
        else:
            self.__dict__.update(built)

    def _maybe_rebuild(self, speed):
        if abs(speed - self.speed) > self.settings.speed_tolerance:
            # The constraint rows mean the same at every speed: the dual of the last solve is
            # a far better start for the new build's solver than its own (zero when new).
            dual = self._solver_dual() if self._z is not None else None
            dual = None if dual is None else np.array(dual)
            self._switch_to(self.settings.grid_speed(speed))
            self._dual = dual

    def _solver_dual(self):
        """Return the dual of the last OSQP solve (``y``; ``None`` with DAQP)."""
        if self._daqp is not None:
            return None
        return self._raw.solution.y if self._raw is not None else self._public_dual

    def prepare(self):
        """
        Set up the QP of every grid speed within ``speed_range`` now, not at its first use.

        The current build stays current and each build is the one :meth:`solve` would set up at
        that speed, so results are unchanged; a speed change within the range then only switches
        between set-up problems.

        :return: the number of builds set up
        """
        current = self._snapshot()
        added = 0
        for key in self.settings.grid_speeds():
            if key not in self._builds:
                self._switch_to(key)
                added += 1
        self.__dict__.update(current)
        return added

    def solve(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev):
        """
        Solve one step and return an :class:`MpcSolution` with a finite input.

        :param errors: ``[e_d, e_h, e_c]`` [m, rad, 1/m]
        :param gamma: measured articulation [rad]
        :param speed: front speed [m/s]
        :param curvature_preview: path curvature of the ``N_p`` prediction intervals [1/m]
        :param alpha_hat: estimated rear slip [rad]
        :param beta_hat: estimated front slip [rad]
        :param u_prev: the input applied in the last period [rad/s]
        :raises ValueError: naming a non-finite, implausible or wrongly shaped argument
        """
        start = time.perf_counter()
        return self._solve(start, *step_inputs(errors, gamma, speed, curvature_preview,
                                               alpha_hat, beta_hat, u_prev,
                                               self.settings.prediction_horizon))

    def _solve(self, start, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat,
               u_prev, x0=None):
        """:meth:`solve` on inputs that :func:`step_inputs` has checked (timed from ``start``)."""
        n_c = self.settings.control_horizon
        q, lower, upper, states = self._qp(errors, gamma, speed, curvature_preview, alpha_hat,
                                           beta_hat, u_prev, x0)
        if x0 is not None:
            gamma = float(x0[prediction.GAMMA])
        if self._daqp is not None:
            status, status_val, iterations, z, accepted = self._solve_daqp(q, lower, upper)
        else:
            status, status_val, iterations, z, accepted = self._solve_osqp(q, lower, upper)
        values = z.tolist() if accepted and z is not None else None
        u_max = self.params.gamma_rate_max
        if values is not None and all(map(math.isfinite, values)):
            plan = [value if -u_max <= value <= u_max else math.copysign(u_max, value)
                    for value in values[:n_c]]
            slack = np.maximum(z[n_c:], 0.0)
            fallback = ''
            self._failures = 0
            if self._daqp is None:
                self._z = self._shift(z)
        else:
            plan, fallback = self._fallback_plan()
            plan = plan.tolist()
            slack = np.zeros(prediction.OUTPUT_SIZE)
            self._z = None
        u = vehicle.saturate_rate(gamma, plan[0], self.settings.control_period, self.params)
        if not math.isfinite(u):
            u, plan, fallback = 0.0, [0.0] * n_c, 'zero'
        plan[0] = u
        plan = np.array(plan)
        self._plan = plan
        # The predicted states x_0..x_Np, one row each: the errors and gamma are views of it.
        states = (states + self._plan_states @ plan).reshape(-1, self._n_x)
        predicted_gamma = states[:, prediction.GAMMA]
        next_gamma = float(predicted_gamma[1])
        tol = 1e-4
        params = self.params
        saturated = (abs(u) >= u_max - tol
                     or next_gamma >= params.gamma_max - tol
                     or next_gamma <= params.gamma_min + tol)
        return MpcSolution(u=u, plan=plan, predicted=states[:, :prediction.OUTPUT_SIZE],
                           predicted_gamma=predicted_gamma, status=status,
                           status_val=int(status_val), iterations=int(iterations),
                           solve_time=time.perf_counter() - start, slack=slack,
                           saturated=saturated, fallback=fallback)

    def _solve_osqp(self, q, lower, upper):
        """Return ``(status, status_val, iterations, z, accepted)`` of one OSQP solve."""
        raw = self._raw
        if raw is not None:
            # The extension object behind osqp.OSQP: the same calls without the wrapper's
            # per-call overhead (clipping to OSQP_INFTY, which the bounds already respect,
            # and copying the info into a namespace), about 40 us a step. Unlike the wrapper,
            # it returns update's exit flag: when OSQP refuses the data it keeps the last
            # step's, and solving would repeat the last command as "solved".
            if raw.update_data_vec(q=q, l=lower, u=upper) != 0:
                return REFUSED_STATUS, -1, 0, None, False
            if self._z is not None:
                raw.warm_start(self._z, self._dual)
            raw.solve()
            info = raw.info
            z = raw.solution.x
        else:
            solver = self._solver
            solver.update(q=q, l=lower, u=upper)
            if self._z is not None:
                solver.warm_start(x=self._z, y=self._dual)
            result = solver.solve(raise_error=False)
            info = result.info
            z = result.x
            self._public_dual = result.y
        self._dual = None
        status_val = info.status_val
        tolerance = self.settings.inaccurate_tolerance
        accepted = (status_val == ACCEPTED_STATUS
                    or (status_val == INACCURATE_STATUS and info.prim_res <= tolerance
                        and info.dual_res <= tolerance))
        return info.status, status_val, info.iter, z, accepted

    def _solve_daqp(self, q, lower, upper):
        """
        Return ``(status, exit flag, iterations, z, accepted)`` of one DAQP solve.

        DAQP starts from the active set of its last solve; after a failure it is set up anew,
        so a bad active set does not carry over.
        """
        solver = self._daqp
        solver.update(f=q, bupper=upper, blower=lower)
        z, _, flag, info = solver.solve()
        if flag != 1:
            self._setup_daqp()
            build = self._builds.get(self.speed)
            if build is not None:  # the kept build of this speed gets the new solver too
                build['_daqp'] = self._daqp
        return DAQP_STATUS.get(flag, f'exit flag {flag}'), flag, info['iterations'], z, \
            flag == 1

    def _shift(self, z):
        n_c = self.settings.control_horizon
        shifted = np.array(z, dtype=float)
        shifted[:n_c - 1] = z[1:n_c]
        return shifted

    def _fallback_plan(self):
        n_c = self.settings.control_horizon
        self._failures += 1
        if self._plan is not None and self._failures < n_c:
            plan = np.concatenate((self._plan[1:], self._plan[-1:]))
            if np.all(np.isfinite(plan)):
                return plan, 'shifted_plan'
        return np.zeros(n_c), 'zero'

    # -- bumpless transfer ---------------------------------------------------------------------

    @property
    def plan(self):
        """Return the last plan ``u_0..u_{Nc-1}`` (``None`` before the first step)."""
        return None if self._plan is None else self._plan.copy()

    def warm_start_from(self, plan):
        """Start the next solve from another controller's last plan (bumpless transfer)."""
        n_c = self.settings.control_horizon
        if plan is None:
            return
        plan = np.asarray(plan, dtype=float)
        if not np.all(np.isfinite(plan)):
            return
        if plan.size == 0:
            return
        values = np.full(n_c, plan[-1])
        count = min(n_c, plan.size)
        values[:count] = plan[:count]
        shifted = np.concatenate((values[1:], values[-1:]))
        self._plan = values
        self._failures = 0
        self._z = np.concatenate((shifted, np.zeros(3)))

    def reset(self):
        """Forget the previous plan and warm start."""
        self._plan = None
        self._z = None
        self._failures = 0
