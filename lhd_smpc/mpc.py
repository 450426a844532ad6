"""
One constrained MPC of the error model on DAQP or OSQP (Nayl et al., MED 2012, §III, eq. 22).

The QP (decision, cost, constraints) is the condensed one of :mod:`lhd_smpc.condensed_qp`,
solved by :mod:`lhd_smpc.qp_solvers`; this module holds the settings, the checks of a step's
inputs and :class:`Mpc`, which keeps one QP build per speed and turns a solution into the
command.

The QP is set up once per build; each step writes its data into the build's buffers, updates
only ``q``, ``l`` and ``u`` and warm-starts (OSQP: from the shifted previous solution; DAQP, a
dense dual active-set solver: from the last active set). The matrices are rebuilt only when the
speed moves by more than ``speed_tolerance`` from the one they were built for, and then for the
nearest multiple of ``speed_tolerance`` (at most half of it off): each such build is kept
(:data:`SPEED_BUILDS`), so a vehicle that speeds up, slows down, stops and reverses sets up each
QP once and then only switches between them. :meth:`Mpc.prepare` sets up the grid within
``speed_range`` ahead (the switching_mpc node does it when it configures), so even the first
pass over a speed profile only switches. A switch starts the new build's OSQP solver from the
primal and the dual of the last solve (the constraint rows mean the same at every speed): a
problem never solved would otherwise start from a zero dual and take hundreds of iterations.

Any speed is valid, negative and zero included: at ``v = 0`` the model keeps ``de_h/dt = g u``
and ``de_c/dt = k u`` (eq. 14 with ``v = 0``: the articulation still turns the front body) while
``e_d`` cannot change, so a stopped vehicle holds its lateral error and steers its heading and
articulation error to zero; nothing divides by the speed.
"""

from dataclasses import dataclass, field
import math
import time
from typing import Tuple

from lhd_smpc import prediction, vehicle
from lhd_smpc.condensed_qp import CondensedQp
from lhd_smpc.qp_solvers import DaqpSolver, setup_osqp, solve_osqp
from lhd_smpc.validation import (finite_number, MAX_ARTICULATION, MAX_CURVATURE,
                                 MAX_LATERAL_ERROR, MAX_SLIP_ESTIMATE, MAX_SPEED, plausible)
import numpy as np

SOLVERS = ('osqp', 'daqp')
# The most QP builds, one per speed, kept for reuse.
SPEED_BUILDS = 128
# A heading error as tracking_error publishes it: wrapped to (-pi, pi].
_WRAPPED = math.pi + 1e-9
# The dtype np.asarray(..., dtype=float) gives (a singleton, so compared by identity).
_DOUBLE = np.dtype(float)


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
        for name in ('actuator_time_constant', 'actuator_delay'):
            finite_number(name, getattr(self, name), 0.0)
        if not isinstance(self.actuator_identification, bool):
            raise ValueError(f'actuator_identification: expected a bool, got '
                             f'{self.actuator_identification!r}')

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
    Check the inputs of one MPC step and return them as Python floats.

    The result is ``(errors (a list of 3), gamma, speed, preview (a list of N_p), alpha_hat,
    beta_hat, u_prev)``, the form the step writes into its data
    (:meth:`lhd_smpc.condensed_qp.CondensedQp.evaluate`). Each must be finite and plausible
    (:mod:`lhd_smpc.validation`): a finite but absurd value would make OSQP refuse the data or
    run out of iterations.

    :raises ValueError: naming the argument
    """
    # The checks on Python floats: faster than numpy's on a few values. All at once first (a
    # NaN fails every comparison; in the preview, where min and max may pass over one, the
    # sum is NaN, and it is finite otherwise, every value being within the bounds); only a
    # failure goes through the checks that name it. Arrays of doubles, as the callers pass
    # them, are taken as they are (np.asarray would return them, at a larger cost).
    if type(errors) is not np.ndarray or errors.dtype is not _DOUBLE:
        errors = np.asarray(errors, dtype=float)
    preview = curvature_preview
    if type(preview) is not np.ndarray or preview.dtype is not _DOUBLE:
        preview = np.asarray(preview, dtype=float)
    if errors.shape == (3,) and preview.shape == (prediction_horizon,):
        e_d, e_h, e_c = errors.tolist()
        values = preview.tolist()
        g, v, alpha, beta, u = (float(gamma), float(speed), float(alpha_hat), float(beta_hat),
                                float(u_prev))
        if (-MAX_LATERAL_ERROR <= e_d <= MAX_LATERAL_ERROR and -_WRAPPED <= e_h <= _WRAPPED
                and -MAX_CURVATURE <= e_c <= MAX_CURVATURE
                and -MAX_ARTICULATION <= g <= MAX_ARTICULATION and -MAX_SPEED <= v <= MAX_SPEED
                and -MAX_SLIP_ESTIMATE <= alpha <= MAX_SLIP_ESTIMATE
                and -MAX_SLIP_ESTIMATE <= beta <= MAX_SLIP_ESTIMATE and -math.inf < u < math.inf
                and -MAX_CURVATURE <= min(values) and max(values) <= MAX_CURVATURE
                and math.isfinite(sum(values))):
            return [e_d, e_h, e_c], g, v, values, alpha, beta, u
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
    return (errors.tolist(), plausible('gamma', gamma, MAX_ARTICULATION),
            plausible('speed', speed, MAX_SPEED), values,
            plausible('alpha_hat', alpha_hat, MAX_SLIP_ESTIMATE),
            plausible('beta_hat', beta_hat, MAX_SLIP_ESTIMATE),
            plausible('u_prev', u_prev, math.inf))


class Mpc:
    """
    The condensed MPC of one mode, on one OSQP or DAQP problem per speed build.

    :param settings: :class:`MpcSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (bounds, lengths, nominal speed)
    :param alpha: the mode's nominal rear slip [rad]
    :param beta: the mode's nominal front slip [rad]
    :param fast: call the solver's own extension directly in the hot path (same solver, less
        Python overhead): OSQP's extension object, DAQP's C functions
        (:class:`lhd_smpc.qp_solvers.DaqpSolver`); ``False`` uses only the public
        ``osqp.OSQP`` and ``daqp.Model`` methods
    :param unconstrained_first: with DAQP, take the QP's unconstrained optimum when it
        satisfies every constraint, which makes it the optimum exactly, and call DAQP only
        otherwise (:meth:`lhd_smpc.condensed_qp.CondensedQp.unconstrained`; such a step
        reports 0 iterations); ``False``: DAQP solves every step. OSQP (ADMM, to its
        tolerance) always solves every step
    :raises ValueError: ``solver='daqp'`` while the daqp package is not installed
    """

    def __init__(self, settings=None, params=None, alpha=0.0, beta=0.0, fast=True,
                 unconstrained_first=True):
        self._fast = fast
        self._unconstrained_first = bool(unconstrained_first)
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
        """Set up the model, the QP and its solver at ``speed``: the current build."""
        s = self.settings
        self.model = prediction.ErrorModel(
            s.model, speed, self.alpha, self.beta, s.control_period, s.prediction_horizon,
            s.control_horizon, self.params, s.error_definition, s.linearization_curvature,
            s.actuator_time_constant)
        self.speed = float(speed)
        qp = self._condensed = CondensedQp(s, self.params, self.model)
        self._hessian = qp.hessian
        self._constraints = qp.constraints
        self._daqp = self._raw = self._solver = None
        if s.solver == 'daqp':
            self._setup_daqp()
        else:
            self._solver, self._raw = setup_osqp(qp, s, self._fast)

    def _setup_daqp(self):
        """Set DAQP up anew on the current build (its settings from :attr:`settings`)."""
        self._daqp = DaqpSolver(self._condensed, self.settings, self._fast)

    # -- the QP of one step --------------------------------------------------------------------

    def qp(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev):
        """
        Return the QP of this step as dense arrays ``(P, q, A, l, u)``.

        OSQP's form: minimise ``z' P z / 2 + q' z`` subject to ``l <= A z <= u``. Used by
        :meth:`solve` and by tests that check the solution against an independent solver.

        :raises ValueError: naming a non-finite, implausible or wrongly shaped argument
            (:func:`step_inputs`)
        """
        errors, gamma, speed, preview, alpha_hat, beta_hat, u_prev = step_inputs(
            errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev,
            self.settings.prediction_horizon)
        self._maybe_rebuild(speed)
        q, lower, upper, _ = self._condensed.evaluate(errors, gamma, None, speed, preview,
                                                      alpha_hat, beta_hat, u_prev)
        return self._hessian, q.copy(), self._constraints, lower.copy(), upper.copy()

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
        u, plan, predicted, predicted_gamma, status, status_val, iterations, slack, \
            saturated, fallback = self._step(*step_inputs(errors, gamma, speed,
                                                          curvature_preview, alpha_hat,
                                                          beta_hat, u_prev,
                                                          self.settings.prediction_horizon))
        return MpcSolution(u=u, plan=plan, predicted=predicted,
                           predicted_gamma=predicted_gamma, status=status,
                           status_val=status_val, iterations=iterations,
                           solve_time=time.perf_counter() - start, slack=slack,
                           saturated=saturated, fallback=fallback)

    def _step(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, u_prev,
              x0=None):
        """
        :meth:`solve` on inputs that :func:`step_inputs` has checked, as a tuple.

        ``x0``: the initial state when it is not ``[errors, gamma]`` (a lag's rate, or a state
        predicted through the dead time); its ``gamma`` is then the one the bounds act on.

        :return: ``(u, plan, predicted, predicted_gamma, status, status_val, iterations,
            slack, saturated, fallback)``, the fields of :class:`MpcSolution` but the time
        """
        settings = self.settings
        if abs(speed - self.speed) > settings.speed_tolerance:
            self._maybe_rebuild(speed)
        condensed = self._condensed
        if x0 is not None:
            gamma = float(x0[prediction.GAMMA])
        daqp = self._daqp
        n_c = settings.control_horizon
        u_max = self.params.gamma_rate_max
        optimum = None
        if daqp is not None and self._unconstrained_first:
            optimum = condensed.unconstrained(errors, gamma, x0, speed, curvature_preview,
                                              alpha_hat, beta_hat, u_prev)
        else:
            condensed.evaluate(errors, gamma, x0, speed, curvature_preview, alpha_hat,
                               beta_hat, u_prev)
        predicted = rates = slacks = None
        if optimum is not None:
            # The QP's optimum, exactly (the slacks 0, no constraint active): DAQP not called.
            # The plan, the slacks and the predicted states are views of the one new array.
            rate_rows, slacks, state_rows = condensed.optimum_parts
            rates = optimum[rate_rows]
            values, predicted = rates.tolist(), optimum[state_rows]
            status, status_val, iterations, z, accepted = 'solved', 1, 0, None, True
        elif daqp is not None:
            status, status_val, iterations, z, accepted = daqp.solve(
                condensed.q, condensed.lower, condensed.upper)
            if status_val != 1:
                self._daqp_failed()
        else:
            status, status_val, iterations, z, accepted, dual = solve_osqp(
                self._solver, self._raw, condensed.q, condensed.lower, condensed.upper,
                self._z, self._dual, settings.inaccurate_tolerance)
            self._dual = None
            if self._raw is None:
                self._public_dual = dual
        if z is not None and accepted:
            values = z.tolist()
        elif optimum is None:
            values = None
        plan, slack, predicted, fallback = self._extract(values, z, optimum, slacks, predicted,
                                                         daqp is None)
        u = vehicle.saturate_rate(gamma, plan[0], settings.control_period, self.params)
        if not math.isfinite(u):
            u, plan, fallback = 0.0, [0.0] * n_c, 'zero'
        plan[0] = u
        if predicted is None:
            plan = np.array(plan)
        elif plan == values:  # the plan u*: its view
            plan = rates
        else:  # not the plan u* predicted
            predicted += condensed.plan_states.dot(np.subtract(plan, values))
            plan = np.array(plan)
        self._plan = plan
        if predicted is None:
            # The predicted states x_0..x_Np: the free response plus the plan's.
            predicted = condensed.plan_states.dot(plan)  # dot: less overhead than @ here
            predicted += condensed.states
        # One row each: the errors and gamma are views of it.
        predicted.shape = (-1, condensed.n_x)
        predicted_gamma = predicted[:, prediction.GAMMA]
        next_gamma = predicted_gamma.item(1)
        tol = 1e-4
        params = self.params
        saturated = (abs(u) >= u_max - tol
                     or next_gamma >= params.gamma_max - tol
                     or next_gamma <= params.gamma_min + tol)
        return (u, plan, predicted[:, :prediction.OUTPUT_SIZE], predicted_gamma, status,
                int(status_val), int(iterations), slack, saturated, fallback)

    def _extract(self, values, z, optimum, slacks, predicted, osqp):
        """
        Return ``(plan, slack, predicted, fallback)`` of a solve, the plan a list in the bounds.

        :param values: the solution ``z`` as a list, or ``None`` (no accepted solution)
        :param z: the solver's solution, ``None`` for the unconstrained optimum
        :param optimum: the unconstrained optimum's array (its ``slacks`` rows), or ``None``
        :param predicted: the predicted states of the optimum's plan, or ``None``
        :param osqp: the solve was OSQP's (its slack is its own buffer, its z shifted to start
            the next solve from)
        """
        n_c = self.settings.control_horizon
        # Finite: their sum is (a few values, none near the float range's end).
        if values is not None and math.isfinite(sum(values)):
            u_max = self.params.gamma_rate_max
            plan = values[:n_c]
            if min(plan) < -u_max or max(plan) > u_max:
                plan = [value if -u_max <= value <= u_max else math.copysign(u_max, value)
                        for value in plan]
            if z is None:
                slack = optimum[slacks]
            else:
                # DAQP returns a new z each solve, so its slack can be a view of it; OSQP's
                # is its own buffer, copied.
                slack = z[n_c:]
                if osqp or min(values[n_c:]) < 0.0:
                    slack = np.maximum(slack, 0.0)
            self._failures = 0
            if osqp:
                self._z = self._shift(z)
            return plan, slack, predicted, ''
        plan, fallback = self._fallback_plan()
        self._z = None
        return plan.tolist(), np.zeros(prediction.OUTPUT_SIZE), None, fallback

    def _daqp_failed(self):
        """Set DAQP up anew after a failed solve, so a bad active set does not carry over."""
        self._setup_daqp()
        build = self._builds.get(self.speed)
        if build is not None:  # the kept build of this speed gets the new solver too
            build['_daqp'] = self._daqp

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
    def fast(self):
        """Return the ``fast`` option the MPC was built with."""
        return self._fast

    @property
    def unconstrained_first(self):
        """Return the ``unconstrained_first`` option the MPC was built with."""
        return self._unconstrained_first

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
