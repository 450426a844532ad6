"""
One constrained MPC of the error model on OSQP (Nayl et al., MED 2012, §III, eq. 22).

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
warm-starts from the shifted previous solution. The matrices are rebuilt only when the speed
moves by more than ``speed_tolerance`` from the one they were built for.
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
ACCEPTED_STATUS = int(osqp.SolverStatus.OSQP_SOLVED)
INACCURATE_STATUS = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
# The status of a step whose data OSQP refused (update_data_vec's exit flag).
REFUSED_STATUS = 'data refused'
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
    :param solver_tolerance: OSQP ``eps_abs`` and ``eps_rel``
    :param max_iterations: OSQP iteration limit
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
    solver_tolerance: float = 1e-6
    max_iterations: int = 4000
    inaccurate_tolerance: float = 1e-3
    actuator_time_constant: float = 0.0
    actuator_delay: float = 0.0
    actuator_identification: bool = False

    def __post_init__(self):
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
    :param status: OSQP status text
    :param status_val: OSQP status value
    :param iterations: OSQP iterations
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
    # The checks on Python floats: faster than numpy's on a few values.
    errors = np.asarray(errors, dtype=float)
    if errors.shape != (3,):
        raise ValueError(f'errors: expected 3 values [e_d, e_h, e_c], got shape {errors.shape}')
    try:
        for name, value, limit in zip(('e_d', 'e_h', 'e_c'), errors.tolist(),
                                      (MAX_LATERAL_ERROR, _WRAPPED, MAX_CURVATURE)):
            plausible(name, value, limit)
    except ValueError as error:
        raise ValueError(f'errors: {error}') from None
    preview = np.asarray(curvature_preview, dtype=float)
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
    The condensed MPC of one mode, on one OSQP problem that is set up once.

    :param settings: :class:`MpcSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (bounds, lengths, nominal speed)
    :param alpha: the mode's nominal rear slip [rad]
    :param beta: the mode's nominal front slip [rad]
    :param fast: call OSQP's extension object directly in the hot path (same solver, less
        Python overhead); ``False`` uses only the public ``osqp.OSQP`` methods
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
        self._build(self.params.speed)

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
        outputs = np.zeros((n_p * 3, n_p * n_x))
        for k in range(n_p):
            outputs[3 * k:3 * k + 3, n_x * k:n_x * k + 3] = np.eye(3)
        gammas = np.zeros((n_p, n_p * n_x))
        gammas[np.arange(n_p), n_x * np.arange(n_p) + prediction.GAMMA] = 1.0
        self._output_index = np.flatnonzero(outputs.sum(axis=0))
        f = outputs @ cond.gamma                                  # (3 N_p, N_c)
        q_bar = np.kron(np.eye(n_p), np.diag(s.q_weights))
        diff = np.eye(n_c) - np.eye(n_c, k=-1)
        mapping = prediction.input_map(n_p, n_c)
        hessian = 2.0 * (f.T @ q_bar @ f + s.r_weight * diff.T @ diff
                         + s.n_weight * mapping.T @ mapping)
        n_z = n_c + 3
        p = np.zeros((n_z, n_z))
        p[:n_c, :n_c] = hessian
        p[n_c:, n_c:] = 2.0 * s.slack_weight * np.eye(3)
        # Linear cost q = H_x x0 + H_c C + H_r r + h_u u_prev + H_s s (first N_c entries).
        self._h_free = 2.0 * f.T @ q_bar            # times (free response - r) stacked
        self._h_u = -2.0 * s.r_weight * diff.T[:, 0]
        self._h_s = -2.0 * s.n_weight * mapping.T
        self._q = np.zeros(n_z)
        self._q[n_c:] = s.slack_linear_weight
        # Constraints: rate bounds, articulation bounds, soft error bounds, slack >= 0.
        g = gammas @ cond.gamma                                   # (N_p, N_c)
        rows = [np.hstack((np.eye(n_c), np.zeros((n_c, 3)))),
                np.hstack((g, np.zeros((n_p, 3))))]
        slack_columns = np.kron(np.ones((n_p, 1)), np.eye(3))
        rows.append(np.hstack((f, -slack_columns)))
        rows.append(np.hstack((f, slack_columns)))
        rows.append(np.hstack((np.zeros((3, n_c)), np.eye(3))))
        a = np.vstack(rows)
        self._rows = {'rate': slice(0, n_c), 'gamma': slice(n_c, n_c + n_p),
                      'upper': slice(n_c + n_p, n_c + n_p + 3 * n_p),
                      'lower': slice(n_c + 4 * n_p, n_c + 7 * n_p),
                      'slack': slice(n_c + 7 * n_p, n_c + 7 * n_p + 3)}
        self._l = np.full(a.shape[0], -OSQP_INFINITY)
        self._u = np.full(a.shape[0], OSQP_INFINITY)
        u_max = self.params.gamma_rate_max
        self._l[self._rows['rate']] = -u_max
        self._u[self._rows['rate']] = u_max
        self._l[self._rows['slack']] = 0.0
        self._bounds = np.tile(np.asarray(s.error_bounds), n_p)
        self._negative_bounds = -self._bounds
        self._upper_rows, self._lower_rows, self._gamma_rows = (
            self._rows['upper'], self._rows['lower'], self._rows['gamma'])
        self._reach = s.control_period * u_max * np.arange(1, n_p + 1)
        self._first_reach = float(self._reach[0])
        self._f = f
        self._g = g
        self._mapping = mapping
        self._hessian = p
        self._constraints = a
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.triu(sparse.csc_matrix(p), format='csc'), self._q,
                           sparse.csc_matrix(a), self._l, self._u, verbose=False,
                           polishing=False, warm_starting=True, eps_abs=s.solver_tolerance,
                           eps_rel=s.solver_tolerance, max_iter=s.max_iterations,
                           check_termination=5)
        raw = getattr(self._solver, '_solver', None)
        fast = self._fast and all(hasattr(raw, name) for name in (
            'update_data_vec', 'warm_start', 'solve', 'info', 'solution'))
        self._raw = raw if fast else None

    # -- the QP of one step --------------------------------------------------------------------

    def qp(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev):
        """
        Return the QP of this step as dense arrays ``(P, q, A, l, u)``.

        OSQP's form: minimise ``z' P z / 2 + q' z`` subject to ``l <= A z <= u``. Used by
        :meth:`solve` and by tests that check the solution against an independent solver.

        :raises ValueError: naming a non-finite, implausible or wrongly shaped argument
            (:func:`step_inputs`)
        """
        return self._qp(*step_inputs(errors, gamma, speed, curvature_preview, alpha_hat,
                                     beta_hat, u_prev, self.settings.prediction_horizon))

    def _qp(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev,
            x0=None):
        """
        :meth:`qp` on inputs that :func:`step_inputs` has checked.

        ``x0``: the initial state when it is not ``[errors, gamma]`` (a lag's rate, or a state
        predicted through the dead time); its ``gamma`` is then the one the bounds act on.
        """
        self._maybe_rebuild(speed)
        model = self.model
        if x0 is None:
            x0 = model.initial_state(errors, gamma)
        else:
            gamma = float(x0[prediction.GAMMA])
        affine, reference, setpoint = model.step_terms(curvature_preview, alpha_hat, beta_hat,
                                                       speed)
        cond = model.condensed
        free = cond.phi @ x0
        if affine is not None:
            free += cond.lam @ affine.ravel()
        outputs = free[self._output_index]
        # The first N_c entries of q; the slack ones are constant.
        if reference is None:
            linear = self._h_free @ outputs
        else:
            linear = self._h_free @ (outputs - np.tile(reference,
                                                       self.settings.prediction_horizon))
        if u_prev:
            linear += self._h_u * u_prev
        if setpoint is not None:
            linear += self._h_s @ setpoint
        q = self._q.copy()
        q[:linear.size] = linear
        lower = self._l.copy()
        upper = self._u.copy()
        # The bounds minus the free response, written straight into their rows.
        np.subtract(self._bounds, outputs, out=upper[self._upper_rows])
        np.subtract(self._negative_bounds, outputs, out=lower[self._lower_rows])
        gamma_free = free[prediction.GAMMA::self._n_x]
        # Hard articulation bound, moved to the nearest reachable value when out of reach.
        params = self.params
        rows = self._gamma_rows
        reach = self._first_reach
        if params.gamma_min - reach < gamma < params.gamma_max + reach:
            np.subtract(params.gamma_min, gamma_free, out=lower[rows])
            np.subtract(params.gamma_max, gamma_free, out=upper[rows])
        else:
            lower[rows] = np.minimum(params.gamma_min, gamma + self._reach) - gamma_free
            upper[rows] = np.maximum(params.gamma_max, gamma - self._reach) - gamma_free
        self._step_cache = (x0, free)
        return self._hessian, q, self._constraints, lower, upper

    def _maybe_rebuild(self, speed):
        if abs(speed - self.speed) > self.settings.speed_tolerance:
            plan = self._plan
            self._build(speed)
            self._plan = plan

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
        _, q, _, lower, upper = self._qp(errors, gamma, speed, curvature_preview, alpha_hat,
                                         beta_hat, u_prev, x0)
        if x0 is not None:
            gamma = float(x0[prediction.GAMMA])
        raw = self._raw
        status, status_val, iterations, z = REFUSED_STATUS, -1, 0, None
        if raw is not None:
            # The extension object behind osqp.OSQP: the same calls without the wrapper's
            # per-call overhead (clipping to OSQP_INFTY, which the bounds already respect,
            # and copying the info into a namespace), about 40 us a step. Unlike the wrapper,
            # it returns update's exit flag: when OSQP refuses the data it keeps the last
            # step's, and solving would repeat the last command as "solved".
            if raw.update_data_vec(q=q, l=lower, u=upper) == 0:
                if self._z is not None:
                    raw.warm_start(self._z, None)
                raw.solve()
                info = raw.info
                status, status_val, iterations, z = (info.status, info.status_val, info.iter,
                                                     raw.solution.x)
        else:
            solver = self._solver
            solver.update(q=q, l=lower, u=upper)
            if self._z is not None:
                solver.warm_start(x=self._z)
            result = solver.solve(raise_error=False)
            info = result.info
            status, status_val, iterations, z = info.status, info.status_val, info.iter, result.x
        accepted = (status_val == ACCEPTED_STATUS
                    or (status_val == INACCURATE_STATUS
                        and info.prim_res <= self.settings.inaccurate_tolerance
                        and info.dual_res <= self.settings.inaccurate_tolerance))
        if accepted and z is not None and all(map(math.isfinite, z.tolist())):
            u_max = self.params.gamma_rate_max
            plan = np.minimum(np.maximum(z[:n_c], -u_max), u_max)
            slack = np.maximum(z[n_c:], 0.0)
            fallback = ''
            self._failures = 0
            self._z = self._shift(z)
        else:
            plan, fallback = self._fallback_plan()
            slack = np.zeros(3)
            self._z = None
        x0, free = self._step_cache
        u = vehicle.saturate_rate(gamma, float(plan[0]), self.settings.control_period, self.params)
        if not math.isfinite(u):
            u, plan, fallback = 0.0, np.zeros(n_c), 'zero'
        plan[0] = u
        self._plan = plan
        # The predicted states x_0..x_Np, one row each: the errors and gamma are views of it.
        n_x = self._n_x
        states = np.empty((free.size // n_x + 1, n_x))
        states[0] = x0
        states[1:] = (free + self.model.condensed.gamma @ plan).reshape(-1, n_x)
        predicted_gamma = states[:, prediction.GAMMA]
        next_gamma = float(predicted_gamma[1])
        tol = 1e-4
        params = self.params
        saturated = (abs(u) >= params.gamma_rate_max - tol
                     or next_gamma >= params.gamma_max - tol
                     or next_gamma <= params.gamma_min + tol)
        return MpcSolution(u=u, plan=plan, predicted=states[:, :prediction.OUTPUT_SIZE],
                           predicted_gamma=predicted_gamma, status=status,
                           status_val=int(status_val), iterations=int(iterations),
                           solve_time=time.perf_counter() - start, slack=slack,
                           saturated=bool(saturated), fallback=fallback)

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
