"""Tests of the condensed MPC on OSQP and DAQP against an independent solve of eq. 22."""

import math
import sys

from lhd_smpc import prediction, vehicle
from lhd_smpc.mpc import Mpc, MpcSettings, SOLVERS
from lhd_smpc.slip import MAX_SLIP
from lhd_smpc.validation import MAX_SLIP_ESTIMATE
import numpy as np
import pytest
from scipy.optimize import minimize

PARAMS = vehicle.VehicleParams()
PREVIEW = 0.1 + 0.02 * np.sin(np.arange(10))

CASES = {
    'interior': {'errors': [0.03, 0.02, 0.01], 'gamma': 0.1, 'u_prev': 0.05, 'beta': 0.03},
    'rate_bound': {'errors': [0.15, 0.15, 0.1], 'gamma': 0.0, 'u_prev': 0.0, 'beta': 0.01},
    'soft_bound': {'errors': [0.6, 0.1, 0.05], 'gamma': 0.2, 'u_prev': 0.2, 'beta': 0.05},
    'articulation_bound': {'errors': [-0.15, -0.1, -0.05], 'gamma': 0.7, 'u_prev': 0.3,
                           'beta': 0.06},
}


def _independent_solve(mpc, errors, gamma, speed, preview, alpha, beta, u_prev):
    """
    Minimise eq. 22 by SLSQP on a step-by-step simulation: no condensed matrix is used.

    The simulation is linear in the decision, so its exact Jacobian is read off by probing it
    with unit inputs; cost and constraints get exact gradients from it.
    """
    s, m = mpc.settings, mpc.model
    n_c, n_p = s.control_horizon, s.prediction_horizon
    n_z = n_c + 3
    x0 = m.initial_state(errors, gamma)
    affine = m.affine_terms(preview, alpha, beta, speed)
    reference = m.reference(beta)
    setpoint = m.input_setpoint(preview, alpha, beta)
    weights = np.tile(s.q_weights, n_p)

    def held(z):
        return np.concatenate((z[:n_c], np.full(n_p - n_c, z[n_c - 1])))

    def states(z):
        return prediction.simulate(m.a_d, m.b_d, x0, held(z), affine).ravel()

    base = states(np.zeros(n_z))
    jacobian = np.column_stack([states(e) - base for e in np.eye(n_z)])
    outputs = np.array([k * 4 + j for k in range(n_p) for j in range(3)])
    gammas = np.arange(n_p) * 4 + 3
    inputs = np.column_stack([held(e) for e in np.eye(n_z)])
    diff = np.column_stack([np.diff(np.concatenate(([0.0], e[:n_c]))) for e in np.eye(n_z)])
    du0 = np.zeros(n_c)
    du0[0] = -u_prev

    def residuals(z):
        y = (base + jacobian @ z)[outputs] - np.tile(reference, n_p)
        return y, diff @ z + du0, inputs @ z - setpoint, z[n_c:]

    def cost(z):
        y, du, u, eps = residuals(z)
        return (y @ (weights * y) + s.r_weight * du @ du + s.n_weight * u @ u
                + s.slack_weight * eps @ eps + s.slack_linear_weight * eps.sum())

    def gradient(z):
        y, du, u, eps = residuals(z)
        g = (2.0 * jacobian[outputs].T @ (weights * y) + 2.0 * s.r_weight * diff.T @ du
             + 2.0 * s.n_weight * inputs.T @ u)
        g[n_c:] += 2.0 * s.slack_weight * eps + s.slack_linear_weight
        return g

    bounds = np.tile(s.error_bounds, n_p)
    slack = np.zeros((3 * n_p, n_z))
    slack[:, n_c:] = np.tile(np.eye(3), (n_p, 1))
    rows = np.vstack((slack - jacobian[outputs], slack + jacobian[outputs],
                      -jacobian[gammas], jacobian[gammas]))

    def inequalities(z):
        x = base + jacobian @ z
        y, eps = x[outputs], np.tile(z[n_c:], n_p)
        return np.concatenate((bounds + eps - y, bounds + eps + y,
                               PARAMS.gamma_max - x[gammas], x[gammas] - PARAMS.gamma_min))

    u_max = PARAMS.gamma_rate_max
    result = minimize(cost, np.zeros(n_z), jac=gradient, method='SLSQP',
                      bounds=[(-u_max, u_max)] * n_c + [(0.0, None)] * 3,
                      constraints=[{'type': 'ineq', 'fun': inequalities,
                                    'jac': lambda z: rows}],
                      options={'ftol': 1e-11, 'maxiter': 1000})
    # Status 8 ('positive directional derivative in line search') is SLSQP stopping at the
    # limit of its precision; the point must still be feasible, and is compared to 1e-4.
    assert result.status in (0, 8), result.message
    assert inequalities(result.x).min() > -1e-8
    return result.x


@pytest.mark.parametrize('solver', SOLVERS)
@pytest.mark.parametrize('model', prediction.MODELS)
@pytest.mark.parametrize('case', sorted(CASES))
def test_qp_solution_matches_an_independent_solve_to_1e_4(model, case, solver):
    c = CASES[case]
    mpc = Mpc(MpcSettings(model=model, error_definition='paper', solver=solver), PARAMS, 0.03,
              0.03)
    args = (np.array(c['errors']), c['gamma'], 2.0, PREVIEW, 0.02, c['beta'])
    solution = mpc.solve(*args, c['u_prev'])
    expected = _independent_solve(mpc, *args, c['u_prev'])
    assert solution.status == 'solved'
    np.testing.assert_allclose(solution.plan, expected[:5], atol=1e-4)
    np.testing.assert_allclose(solution.slack, expected[5:], atol=1e-4)
    if case == 'soft_bound':
        assert solution.slack[0] > 0.1
    if case == 'rate_bound':
        assert solution.saturated and abs(solution.u) == pytest.approx(0.5, abs=1e-6)
    if case == 'articulation_bound':
        assert solution.predicted_gamma.max() == pytest.approx(PARAMS.gamma_max, abs=1e-4)


def test_qp_cost_is_eq_22_up_to_a_constant():
    """The condensed (P, q) equals the summed cost of eq. 22 for any plan, less a constant."""
    mpc = Mpc(MpcSettings(error_definition='paper'), PARAMS, 0.02, 0.02)
    s, m = mpc.settings, mpc.model
    errors, gamma, alpha, beta, u_prev = np.array([0.1, -0.05, 0.02]), 0.2, 0.02, 0.04, 0.1
    p, q, _, _, _ = mpc.qp(errors, gamma, 2.0, PREVIEW, alpha, beta, u_prev)
    x0 = m.initial_state(errors, gamma)
    affine = m.affine_terms(PREVIEW, alpha, beta, 2.0)
    rng = np.random.default_rng(5)
    differences = []
    for _ in range(5):
        z = np.concatenate((rng.normal(size=5) * 0.3, np.abs(rng.normal(size=3))))
        held = np.concatenate((z[:5], np.full(5, z[4])))
        y = prediction.simulate(m.a_d, m.b_d, x0, held, affine)[:, :3] - m.reference(beta)
        du = np.diff(np.concatenate(([u_prev], z[:5])))
        cost = (np.sum(y ** 2 * np.array(s.q_weights)) + s.r_weight * du @ du
                + s.n_weight * np.sum((held - m.input_setpoint(PREVIEW, alpha, beta)) ** 2)
                + s.slack_weight * z[5:] @ z[5:] + s.slack_linear_weight * z[5:].sum())
        differences.append(cost - (0.5 * z @ p @ z + q @ z))
    np.testing.assert_allclose(differences, differences[0], atol=1e-9)


@pytest.mark.parametrize('solver', SOLVERS)
@pytest.mark.parametrize('seed', range(6))
def test_constraints_hold_on_the_returned_plan(seed, solver):
    rng = np.random.default_rng(seed)
    mpc = Mpc(MpcSettings(solver=solver), PARAMS, 0.01, 0.01)
    tol = 1e-5
    for _ in range(10):
        errors = rng.normal(size=3) * np.array([0.3, 0.2, 0.1])
        gamma = rng.uniform(-0.78, 0.78)
        solution = mpc.solve(errors, gamma, 2.0, rng.uniform(-0.2, 0.2, size=10), 0.01,
                             rng.uniform(-0.09, 0.09), rng.uniform(-0.5, 0.5))
        assert solution.status == 'solved'
        assert np.all(np.abs(solution.plan) <= PARAMS.gamma_rate_max + 1e-12)
        assert np.all(solution.predicted_gamma[1:] <= PARAMS.gamma_max + tol)
        assert np.all(solution.predicted_gamma[1:] >= PARAMS.gamma_min - tol)
        excess = np.abs(solution.predicted[1:]) - np.array(mpc.settings.error_bounds)
        assert np.all(excess <= solution.slack + tol)
        assert np.all(solution.slack >= 0.0)


@pytest.mark.parametrize('solver', SOLVERS)
def test_infeasible_hard_bounds_still_give_a_finite_command_via_the_slack(solver):
    """A 1 m lateral error with a 0.2 m hard bound has no solution; the slack makes one."""
    mpc = Mpc(MpcSettings(solver=solver), PARAMS)
    solution = mpc.solve(np.array([1.0, 0.4, 0.3]), 0.0, 2.0, np.zeros(10), 0.0, 0.0, 0.0)
    assert solution.status == 'solved' and solution.fallback == ''
    assert np.isfinite(solution.u) and abs(solution.u) <= PARAMS.gamma_rate_max
    assert solution.slack[0] > 0.5 and solution.slack[1] > 0.1


@pytest.mark.parametrize('solver', SOLVERS)
def test_articulation_beyond_its_bound_is_steered_back_at_the_full_rate(solver):
    mpc = Mpc(MpcSettings(solver=solver), PARAMS)
    solution = mpc.solve(np.zeros(3), 0.9, 2.0, np.zeros(10), 0.0, 0.0, 0.0)
    assert solution.status == 'solved'
    assert solution.u == pytest.approx(-PARAMS.gamma_rate_max, abs=1e-6)


def test_a_failed_solve_falls_back_to_the_shifted_plan_then_to_zero():
    mpc = Mpc(MpcSettings(max_iterations=1, solver='osqp'), PARAMS)
    plan = np.array([0.1, 0.2, 0.3, 0.4, 0.45])
    mpc.warm_start_from(plan)
    args = (np.array([0.1, 0.0, 0.0]), 0.0, 2.0, np.zeros(10), 0.0, 0.0, 0.0)
    outputs = []
    for _ in range(6):
        solution = mpc.solve(*args)
        assert solution.status != 'solved' and np.isfinite(solution.u)
        assert solution.iterations == 1
        outputs.append((solution.fallback, round(solution.u, 9)))
    assert outputs == [('shifted_plan', 0.2), ('shifted_plan', 0.3), ('shifted_plan', 0.4),
                       ('shifted_plan', 0.45), ('zero', 0.0), ('zero', 0.0)]


class _Refusing:
    """OSQP's extension object, except that every data update is refused (exit flag 1)."""

    def __init__(self, raw):
        self._wrapped = raw

    def update_data_vec(self, **_):
        return 1

    def __getattr__(self, name):
        return getattr(self._wrapped, name)


def test_data_that_osqp_refuses_gives_the_fallback_not_the_last_command_again():
    mpc = Mpc(MpcSettings(solver='osqp'), PARAMS)
    args = (np.array([0.1, 0.0, 0.0]), 0.0, 2.0, np.zeros(10), 0.0, 0.0, 0.0)
    first = mpc.solve(*args)
    assert first.status == 'solved'
    mpc._raw = _Refusing(mpc._raw)
    refused = mpc.solve(np.array([-0.1, 0.0, 0.0]), 0.0, 2.0, np.zeros(10), 0.0, 0.0, first.u)
    assert refused.status == 'data refused' and refused.iterations == 0
    assert refused.fallback == 'shifted_plan'
    assert refused.u == pytest.approx(first.plan[1])


@pytest.mark.parametrize('index, value, match', [
    (0, np.array([2e30, 0.0, 0.0]), 'e_d'),
    (0, np.array([0.0, 1e308, 0.0]), 'e_h'),
    (0, np.array([0.0, 4.0, 0.0]), 'e_h'),
    (0, np.array([0.0, 0.0, -1e308]), 'e_c'),
    (0, np.zeros(4), 'errors'),
    (1, 10.0, 'gamma'),
    (2, math.nan, 'speed'),
    (2, 1e20, 'speed'),
    (3, np.zeros(11), 'curvature_preview'),
    (3, np.linspace(0.0, 0.1, 11), 'curvature_preview'),
    (3, np.full(10, 1e9), 'curvature_preview'),
    (4, math.nan, 'alpha_hat'),
    (5, 10.0, 'beta_hat'),
    (6, math.inf, 'u_prev'),
])
def test_solve_refuses_implausible_or_misshaped_input_and_keeps_its_plan(index, value, match):
    mpc = Mpc(MpcSettings(), PARAMS)
    args = [np.array([0.1, 0.02, 0.0]), 0.1, 2.0, PREVIEW, 0.01, 0.02, 0.0]
    first = mpc.solve(*args)
    bad = list(args)
    bad[index] = value
    with pytest.raises(ValueError, match=match):
        mpc.solve(*bad)
    again, fresh = mpc.solve(*args[:-1], first.u), Mpc(MpcSettings(), PARAMS)
    fresh.solve(*args)
    np.testing.assert_allclose(again.plan, fresh.solve(*args[:-1], first.u).plan, atol=1e-9)


def test_warm_start_cuts_the_iterations_of_a_repeated_solve():
    mpc = Mpc(MpcSettings(), PARAMS)
    args = (np.array([0.1, 0.05, 0.02]), 0.1, 2.0, np.full(10, 0.1), 0.0, 0.02, 0.0)
    cold = mpc.solve(*args)
    warm = mpc.solve(*args[:-1], cold.u)
    assert warm.iterations <= cold.iterations
    assert warm.solve_time > 0.0


@pytest.mark.parametrize('solver', SOLVERS)
def test_speed_change_rebuilds_the_matrices(solver):
    mpc = Mpc(MpcSettings(speed_tolerance=0.1, solver=solver), PARAMS)
    mpc.solve(np.zeros(3), 0.0, 2.0, np.zeros(10), 0.0, 0.0, 0.0)
    assert mpc.model.a[0, 1] == pytest.approx(2.0)
    solution = mpc.solve(np.array([0.1, 0.0, 0.0]), 0.0, 1.0, np.zeros(10), 0.0, 0.0, 0.0)
    assert mpc.model.a[0, 1] == pytest.approx(1.0)
    assert solution.status == 'solved'
    fresh = Mpc(MpcSettings(solver=solver), PARAMS.__class__(speed=1.0)).solve(
        np.array([0.1, 0.0, 0.0]), 0.0, 1.0, np.zeros(10), 0.0, 0.0, 0.0)
    np.testing.assert_allclose(solution.plan, fresh.plan, atol=1e-5)


def test_speed_builds_are_on_the_tolerance_grid_and_reused():
    mpc = Mpc(MpcSettings(speed_tolerance=0.1), PARAMS)
    zero = (np.zeros(3), 0.0)
    mpc.solve(*zero, 1.04, np.zeros(10), 0.0, 0.0, 0.0)
    built = mpc.model
    assert built.a[0, 1] == pytest.approx(1.0)  # the nearest multiple of 0.1 m/s
    mpc.solve(*zero, -1.5, np.zeros(10), 0.0, 0.0, 0.0)
    assert mpc.model.a[0, 1] == pytest.approx(-1.5)
    mpc.solve(*zero, 0.97, np.zeros(10), 0.0, 0.0, 0.0)
    assert mpc.model is built, 'the build for 1.0 m/s is kept, not set up again'


def test_prepare_sets_up_the_grid_ahead_and_changes_no_result():
    settings = MpcSettings(speed_tolerance=0.1, speed_range=(-1.5, 2.0))
    prepared, lazy = Mpc(settings, PARAMS, 0.02, 0.03), Mpc(settings, PARAMS, 0.02, 0.03)
    current = prepared.model
    assert prepared.prepare() == 35  # -1.5 ... 2.0 m/s; 2.0 m/s is the build it started with
    assert prepared.model is current and prepared.speed == 2.0, 'the current build stays'
    assert prepared.prepare() == 0
    grid = sorted(prepared._builds)
    assert len(grid) == 36
    np.testing.assert_allclose(grid, np.arange(-15, 21) * 0.1, atol=1e-12)
    # Each build is the direct build at its speed.
    direct = Mpc(settings, vehicle.VehicleParams(speed=grid[7]), 0.02, 0.03)
    np.testing.assert_array_equal(prepared._builds[grid[7]]['_hessian'], direct._hessian)
    np.testing.assert_array_equal(prepared._builds[grid[7]]['_constraints'],
                                  direct._constraints)
    # Stop-and-go and reverse: no build set up in a step, the same plans as built on the way.
    models = {id(build['model']) for build in prepared._builds.values()}
    errors = np.array([0.05, -0.02, 0.01])
    u_prev = 0.0
    for speed in (2.0, 1.43, 0.71, 0.04, 0.0, -0.38, -1.5, -0.66, 0.0, 0.9, 2.0):
        first = prepared.solve(errors, 0.1, speed, PREVIEW, 0.02, 0.03, u_prev)
        second = lazy.solve(errors, 0.1, speed, PREVIEW, 0.02, 0.03, u_prev)
        assert id(prepared.model) in models, speed
        assert first.u == second.u and np.array_equal(first.plan, second.plan), speed
        u_prev = first.u
    assert len(prepared._builds) == 36


@pytest.mark.parametrize('fast', [True, False])
def test_a_switch_of_speed_builds_starts_from_the_last_dual(fast):
    settings = MpcSettings(solver='osqp')  # the dual of an ADMM solve (DAQP has none to give)
    args = (np.array([0.05, -0.02, 0.01]), 0.1)
    mpc = Mpc(settings, PARAMS, fast=fast)
    mpc.prepare()
    first = mpc.solve(*args, 2.0, PREVIEW, 0.0, 0.02, 0.0)
    switched = mpc.solve(*args, 1.5, PREVIEW, 0.0, 0.02, first.u)
    assert mpc.speed == pytest.approx(1.5) and switched.fallback == ''
    # The same step on the same (never solved) build, from the same plan but a zero dual:
    cold = Mpc(settings, vehicle.VehicleParams(speed=1.5), fast=fast)
    cold.warm_start_from(first.plan[1:])
    unaided = cold.solve(*args, 1.5, PREVIEW, 0.0, 0.02, first.u)
    assert switched.iterations * 2 < unaided.iterations, (switched.iterations,
                                                          unaided.iterations)
    np.testing.assert_allclose(switched.plan, unaided.plan, atol=1e-3)


def test_a_speed_outside_the_prepared_range_is_set_up_when_first_met():
    mpc = Mpc(MpcSettings(speed_range=(0.0, 1.0)), PARAMS)
    mpc.prepare()
    mpc.solve(np.zeros(3), 0.0, -2.5, np.zeros(10), 0.0, 0.0, 0.0)
    assert mpc.model.a[0, 1] == pytest.approx(-2.5) and len(mpc._builds) == 13


def test_no_grid_is_prepared_without_a_speed_tolerance():
    mpc = Mpc(MpcSettings(speed_tolerance=0.0), PARAMS)
    assert mpc.prepare() == 0 and len(mpc._builds) == 1


@pytest.mark.parametrize('speed', [0.0, 1e-9, -1e-9, 0.04])
def test_at_standstill_the_mpc_turns_the_front_body_and_holds_the_lateral_error(speed):
    mpc = Mpc(MpcSettings(), PARAMS)
    result = mpc.solve(np.array([0.1, 0.05, 0.0]), 0.0, speed, np.zeros(10), 0.0, 0.0, 0.0)
    assert math.isfinite(result.u) and abs(result.u) <= PARAMS.gamma_rate_max
    assert result.fallback == ''
    assert result.u < -0.01, 'e_h > 0 is turned back by articulating (eq. 14 with v = 0)'
    assert abs(result.predicted[-1, 1]) < 0.05
    np.testing.assert_allclose(result.predicted[:, 0], 0.1, atol=1e-3)


@pytest.mark.parametrize('field, value, match', [
    ('control_horizon', 11, 'control_horizon'),
    ('control_period', 0.0, 'control_period'),
    ('control_period', -0.2, 'control_period'),
    ('r_weight', -1.0, 'r_weight'),
    ('q_weights', (1.0, -1.0, 1.0), r'q_weights\[1\]'),
    ('q_weights', (1.0, 1.0), 'q_weights'),
    ('error_bounds', (0.2, 0.0, 0.2), r'error_bounds\[1\]'),
    ('model', 'linear', 'model'),
    ('prediction_horizon', 0, 'prediction_horizon'),
    ('slack_weight', 0.0, 'slack_weight'),
    ('n_weight', float('nan'), 'n_weight'),
    ('speed_range', (1.0, -1.0), 'speed_range: lowest'),
    ('speed_range', (0.0,), 'speed_range'),
    ('speed_range', (0.0, float('inf')), r'speed_range\[1\]'),
    ('speed_range', (-10.0, 10.0), 'speed_range, speed_tolerance: 201 speeds'),
    ('solver', 'qpoases', 'solver'),
    ('actuator_time_constant', -0.1, 'actuator_time_constant'),
    ('actuator_time_constant', float('nan'), 'actuator_time_constant'),
    ('actuator_delay', -0.05, 'actuator_delay'),
    ('actuator_delay', float('inf'), 'actuator_delay'),
    ('actuator_identification', 1, 'actuator_identification'),
])
def test_settings_refuse_bad_values_naming_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        MpcSettings(**{field: value})


def test_the_fast_path_and_the_public_osqp_api_give_the_same_plans():
    fast, public = (Mpc(MpcSettings(solver='osqp'), PARAMS),
                    Mpc(MpcSettings(solver='osqp'), PARAMS, fast=False))
    assert fast._raw is not None and public._raw is None
    u_fast = u_public = 0.0
    for k in range(5):
        args = (np.array([0.2 - 0.04 * k, 0.05, 0.01]), 0.05 * k, 2.0, PREVIEW, 0.01, 0.03)
        a, b = fast.solve(*args, u_fast), public.solve(*args, u_public)
        np.testing.assert_allclose(a.plan, b.plan, atol=1e-9)
        assert a.iterations == b.iterations and a.status == b.status
        u_fast, u_public = a.u, b.u


def _daqp_steps(mpc, count=12, seed=5):
    """Solve ``count`` steps with varying previews; return the solutions."""
    rng = np.random.default_rng(seed)
    u_prev, solutions = 0.0, []
    for _ in range(count):
        args = (rng.normal(size=3) * np.array([0.3, 0.2, 0.1]), rng.uniform(-0.78, 0.78), 2.0,
                rng.uniform(-0.2, 0.2, size=10), 0.01, rng.uniform(-0.09, 0.09))
        solutions.append(mpc.solve(*args, u_prev))
        u_prev = solutions[-1].u
    return solutions


def _assert_same_solutions(first, second):
    for a, b in zip(first, second):
        assert (a.u, a.status, a.status_val, a.iterations) == \
            (b.u, b.status, b.status_val, b.iterations)
        for name in ('plan', 'predicted', 'predicted_gamma', 'slack'):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_the_daqp_c_path_and_the_public_daqp_api_give_the_same_solutions():
    # DAQP on every step (not the unconstrained optimum first): the two paths meet each one.
    fast, public = (Mpc(MpcSettings(solver='daqp'), PARAMS, unconstrained_first=False),
                    Mpc(MpcSettings(solver='daqp'), PARAMS, fast=False,
                        unconstrained_first=False))
    _assert_same_solutions(_daqp_steps(fast), _daqp_steps(public))
    assert fast._daqp._c is not None and public._daqp._c is None
    # Other arrays than the build's go through daqp.Model, which then reads them: the next
    # step on the build's buffers goes through it too (pointing it back), then the C path.
    q, lower, upper, _ = fast._condensed.evaluate(np.zeros(3), 0.0, None, 2.0, PREVIEW, 0.0,
                                                  0.0, 0.0)
    copies = (q.copy(), lower.copy(), upper.copy())
    z = fast._daqp.solve(*copies)[3]
    assert fast._daqp._c is None
    np.testing.assert_array_equal(fast._daqp.solve(q, lower, upper)[3], z)
    assert fast._daqp._c is not None


def test_daqp_fields_not_where_its_source_puts_them_leave_the_public_api(monkeypatch):
    from lhd_smpc import qp_solvers
    monkeypatch.setattr(qp_solvers, '_PROBLEM_F', qp_solvers._PROBLEM_BUPPER)
    moved = Mpc(MpcSettings(solver='daqp'), PARAMS, unconstrained_first=False)
    public = Mpc(MpcSettings(solver='daqp'), PARAMS, fast=False, unconstrained_first=False)
    _assert_same_solutions(_daqp_steps(moved), _daqp_steps(public))
    assert moved._daqp._c is None and moved._daqp._functions is None


@pytest.mark.parametrize('actuator_time_constant', [0.0, 0.3])
@pytest.mark.parametrize('model', prediction.MODELS)
def test_the_unconstrained_optimum_taken_first_is_daqps_solution_to_1e_9(model,
                                                                         actuator_time_constant):
    """
    Where the minimiser of the cost meets every constraint it is the optimum, without DAQP.

    Steps near the path (the minimiser feasible: 0 iterations), far from it (a bound active),
    and with the articulation beyond the reach of its bound (the bound moved; with the ideal
    actuator, whose reach the moved bound is): the same solutions as DAQP solving every step,
    whose active sets differ.
    """
    settings = MpcSettings(model=model, solver='daqp',
                           actuator_time_constant=actuator_time_constant)
    first = Mpc(settings, PARAMS, 0.03, 0.03)
    every = Mpc(settings, PARAMS, 0.03, 0.03, unconstrained_first=False)
    rng = np.random.default_rng(11)
    u_first = u_every = 0.0
    taken = 0
    for k in range(90):
        scale = (0.02, 0.5, 0.05)[k % 3]
        beyond = k % 9 == 8 and actuator_time_constant == 0.0
        gamma = rng.uniform(0.9, 1.0) * (-1) ** k if beyond else rng.uniform(-0.7, 0.7)
        args = (rng.normal(size=3) * scale * np.array([1.0, 0.5, 0.2]), gamma, 2.0,
                0.05 + 0.05 * rng.uniform(-1.0, 1.0, size=10), 0.02, rng.uniform(0.0, 0.06))
        a, b = first.solve(*args, u_first), every.solve(*args, u_every)
        assert a.status == b.status == 'solved' and a.fallback == b.fallback == ''
        assert b.iterations >= 1
        taken += a.iterations == 0
        for name in ('u', 'plan', 'predicted', 'predicted_gamma', 'slack'):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=1e-9,
                                       err_msg=name)
        assert a.saturated == b.saturated
        u_first, u_every = a.u, b.u
    assert 20 <= taken <= 70, taken


def test_the_unconstrained_minimiser_map_needs_a_well_conditioned_positive_hessian():
    from lhd_smpc.qp_solvers import MAX_CONDITION, unconstrained_minimiser_map
    rng = np.random.default_rng(2)
    root = rng.normal(size=(5, 5))
    hessian = root @ root.T + np.eye(5)
    linear = rng.normal(size=(5, 7))
    np.testing.assert_allclose(hessian @ unconstrained_minimiser_map(hessian, linear), -linear,
                               atol=1e-12)
    assert unconstrained_minimiser_map(-hessian, linear) is None
    assert unconstrained_minimiser_map(np.diag([1.0, 1.0, 1.0, 1.0, 0.0]), linear) is None
    assert unconstrained_minimiser_map(np.diag([1.0, 1.0, 1.0, 1.0, 0.1 / MAX_CONDITION]),
                                       linear) is None


def test_without_the_unconstrained_map_every_step_goes_to_daqp(monkeypatch):
    from lhd_smpc import qp_solvers
    monkeypatch.setattr(qp_solvers, 'unconstrained_minimiser_map', lambda hessian, linear: None)
    mpc = Mpc(MpcSettings(solver='daqp'), PARAMS)
    solution = mpc.solve(np.array([0.01, 0.0, 0.0]), 0.0, 2.0, np.full(10, 0.05), 0.0, 0.0, 0.0)
    assert solution.status == 'solved' and solution.iterations >= 1


@pytest.mark.parametrize('solver', SOLVERS)
def test_a_slip_estimate_past_the_largest_simulated_slip_is_still_solved(solver):
    """The EKF's estimate of the largest slip the simulator makes (0.5 rad) passes it."""
    assert MAX_SLIP_ESTIMATE >= 2.0 * MAX_SLIP
    solution = Mpc(MpcSettings(solver=solver), PARAMS).solve(np.zeros(3), 0.1, 2.0, PREVIEW,
                                                             0.55, 0.55, 0.0)
    assert solution.status == 'solved' and math.isfinite(solution.u)


def test_daqp_at_its_iteration_limit_falls_back_and_then_solves_again():
    """A failed DAQP solve gives the shifted plan; the next one starts afresh and is solved."""
    args = (np.array([0.6, 0.1, 0.05]), 0.2, 2.0, PREVIEW, 0.02, 0.05)
    reference = Mpc(MpcSettings(solver='daqp'), PARAMS).solve(*args, 0.2)
    assert reference.iterations > 1
    mpc = Mpc(MpcSettings(solver='daqp', max_iterations=1), PARAMS)
    plan = np.array([0.1, 0.2, 0.3, 0.4, 0.45])
    mpc.warm_start_from(plan)
    failed = mpc.solve(*args, 0.2)
    assert failed.status == 'maximum iterations reached' and failed.status_val == -4
    assert failed.fallback == 'shifted_plan' and failed.u == pytest.approx(0.2)
    mpc.settings = MpcSettings(solver='daqp')
    mpc._setup_daqp()
    again = mpc.solve(*args, 0.2)
    assert again.status == 'solved' and again.fallback == ''
    np.testing.assert_allclose(again.plan, reference.plan, atol=1e-9)


def test_daqp_selected_but_not_installed_is_refused_by_name(monkeypatch):
    monkeypatch.setitem(sys.modules, 'daqp', None)
    with pytest.raises(ValueError, match="solver: 'daqp' needs the Python package daqp"):
        Mpc(MpcSettings(solver='daqp'), PARAMS)


def test_osqp_and_daqp_give_the_same_plans_to_1e_4():
    """The same QP: OSQP to its 1e-6 tolerance, DAQP to its active set's exact optimum."""
    rng = np.random.default_rng(3)
    osqp_mpc, daqp_mpc = (Mpc(MpcSettings(solver=solver), PARAMS, 0.01, 0.01)
                          for solver in SOLVERS)
    u_prev = 0.0
    for _ in range(30):
        args = (rng.normal(size=3) * np.array([0.3, 0.2, 0.1]), rng.uniform(-0.78, 0.78), 2.0,
                rng.uniform(-0.2, 0.2, size=10), 0.01, rng.uniform(-0.09, 0.09))
        a, b = osqp_mpc.solve(*args, u_prev), daqp_mpc.solve(*args, u_prev)
        assert a.status == b.status == 'solved'
        np.testing.assert_allclose(b.plan, a.plan, atol=1e-4)
        np.testing.assert_allclose(b.slack, a.slack, atol=1e-4)
        np.testing.assert_allclose(b.predicted, a.predicted, atol=1e-4)
        u_prev = a.u
