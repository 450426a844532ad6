"""Tests of the per-mode error models, the exact ZOH and the condensed prediction."""

import math

from lhd_smpc import prediction, vehicle
from lhd_smpc.geometry import wrap_angle
import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm

PARAMS = vehicle.VehicleParams()


def test_paper_matrices_are_eqs_20_21_as_printed():
    a, b = prediction.paper_matrices(2.0, 0.02, 0.03, PARAMS)
    expected_a = np.zeros((4, 4))
    expected_a[0, 1] = expected_a[1, 2] = 2.0
    np.testing.assert_array_equal(a, expected_a)
    square = 1.4 ** 2
    np.testing.assert_allclose(b, [0.0, 0.6 * (1.0 + 0.03 - 0.04) / square,
                                   (0.8 + 0.6 * (1.0 + 0.0004 - 0.0006)) / square, 1.0])


def test_slip_aware_b_is_the_linearisation_at_the_steady_articulation():
    alpha, beta, curvature = 0.03, 0.06, 0.1
    _, b = prediction.slip_aware_matrices(2.0, alpha, beta, PARAMS, curvature)
    gamma_star = vehicle.steady_articulation(curvature, alpha, beta, PARAMS)
    assert vehicle.steady_state_curvature(gamma_star, alpha, beta, PARAMS) == \
        pytest.approx(curvature, abs=1e-12)
    h = 1e-6
    slope = (vehicle.steady_state_curvature(gamma_star + h, alpha, beta, PARAMS)
             - vehicle.steady_state_curvature(gamma_star - h, alpha, beta, PARAMS)) / (2 * h)
    assert b[2] == pytest.approx(slope, rel=1e-7)
    # g: the yaw rate per unit articulation rate of eq. 14, dimensionless.
    rate = (vehicle.yaw_rate(gamma_star, 2.0, 0.1, alpha, beta, PARAMS)
            - vehicle.yaw_rate(gamma_star, 2.0, 0.0, alpha, beta, PARAMS)) / 0.1
    assert b[1] == pytest.approx(rate, rel=1e-9)


def test_correct_b_changes_about_0p4_percent_over_the_slip_range_paper_b2_is_half():
    """B barely depends on the slip: switching B alone cannot remove the slip's offsets."""
    slips = np.linspace(0.0, 0.09, 10)
    bs = np.array([prediction.slip_aware_matrices(2.0, s, s, PARAMS)[1] for s in slips])
    change = np.abs(bs[:, 1:3] / bs[0, 1:3] - 1.0).max(axis=0)
    assert change.max() < 0.0045, f'relative change of B_2, B_3: {change}'
    # The paper's B_2 = l_f / (l_f + l_r)^2 [1/m] at zero slip, against g = l_r / (l_f + l_r).
    _, paper_b = prediction.paper_matrices(2.0, 0.0, 0.0, PARAMS)
    assert paper_b[1] == pytest.approx(0.6 / 1.96)
    assert bs[0, 1] == pytest.approx(0.8 / 1.4)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_expm_matches_scipy(seed):
    matrix = np.random.default_rng(seed).normal(size=(6, 6)) * (seed + 0.5)
    np.testing.assert_allclose(prediction.expm(matrix), scipy_expm(matrix), rtol=1e-11,
                               atol=1e-12)


@pytest.mark.parametrize('curvature', [0.0, 0.2])
def test_zoh_is_exact_against_a_fine_integration(curvature):
    a, b = prediction.slip_aware_matrices(2.0, 0.02, 0.04, PARAMS, curvature)
    c = np.array([0.1, -0.05, 0.02, 0.0])
    a_d, b_d, e_d = prediction.discretize(a, b, 0.2)
    x0 = np.array([0.1, -0.05, 0.02, 0.3])
    u = 0.4
    x = x0.copy()
    steps = 2000
    dt = 0.2 / steps
    f = (lambda state: a @ state + b * u + c)
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(a_d @ x0 + b_d * u + e_d @ c, x, atol=1e-12)


def test_paper_discretisation_is_the_finite_series_of_the_nilpotent_a():
    a, b = prediction.paper_matrices(2.0, 0.01, 0.01, PARAMS)
    t = 0.2
    a_d, b_d, _ = prediction.discretize(a, b, t)
    np.testing.assert_allclose(a_d, np.eye(4) + a * t + a @ a * t * t / 2, atol=1e-15)
    np.testing.assert_allclose(b_d, (np.eye(4) * t + a * t * t / 2 + a @ a * t ** 3 / 6) @ b,
                               atol=1e-15)


def test_discretize_rejects_a_non_positive_period():
    a, b = prediction.paper_matrices(2.0, 0.0, 0.0, PARAMS)
    with pytest.raises(ValueError, match='period'):
        prediction.discretize(a, b, 0.0)


@pytest.mark.parametrize('model', prediction.MODELS)
def test_condensed_prediction_equals_step_by_step_simulation(model):
    m = prediction.ErrorModel(model, 2.0, 0.02, 0.03, 0.2, 10, 5, PARAMS, 'paper', 0.05)
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=4) * 0.1
    plan = rng.normal(size=5) * 0.3
    preview = 0.1 + 0.05 * np.sin(np.arange(10))
    affine = m.affine_terms(preview, 0.02, 0.05, 2.0)
    held = np.concatenate((plan, np.full(5, plan[-1])))
    step_by_step = prediction.simulate(m.a_d, m.b_d, x0, held, affine)
    np.testing.assert_allclose(m.condensed.predict(x0, plan, affine), step_by_step,
                               atol=1e-13)


def test_input_map_holds_the_last_move():
    np.testing.assert_array_equal(prediction.input_map(4, 2) @ np.array([1.0, 2.0]),
                                  [1.0, 2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match='control_horizon'):
        prediction.condense(np.eye(4), np.ones(4), 3, 4)


def test_error_model_rejects_an_unknown_model():
    with pytest.raises(ValueError, match='model'):
        prediction.ErrorModel('kinematic', 2.0, 0.0, 0.0, 0.2, 10, 5, PARAMS)
    with pytest.raises(ValueError, match='error_definition'):
        prediction.ErrorModel('paper', 2.0, 0.0, 0.0, 0.2, 10, 5, PARAMS, 'course')


def test_curvature_preview_enters_as_jumps_and_input_setpoint():
    m = prediction.ErrorModel('slip_aware', 2.0, 0.0, 0.0, 0.2, 4, 2, PARAMS)
    preview = np.array([0.0, 0.0, 0.1, 0.1])
    terms = m.affine_terms(preview, 0.01, 0.03, 2.0)
    np.testing.assert_allclose(terms[:, prediction.E_C], [0.0, -0.1, 0.0, 0.0])
    np.testing.assert_array_equal(np.delete(terms, prediction.E_C, axis=1), 0.0)
    gamma_star = vehicle.steady_articulation(preview, 0.01, 0.03, PARAMS)
    np.testing.assert_allclose(m.input_setpoint(preview, 0.01, 0.03),
                               [0.0, (gamma_star[2] - gamma_star[1]) / 0.2, 0.0, 0.0])
    paper = prediction.ErrorModel('paper', 2.0, 0.0, 0.0, 0.2, 4, 2, PARAMS)
    assert not paper.affine_terms(preview, 0.01, 0.03, 2.0).any()
    assert not paper.input_setpoint(preview, 0.01, 0.03).any()


def test_steady_turn_is_an_equilibrium_of_the_slip_aware_model_not_of_the_paper_model():
    """On a circle with slip beta the body heading error is -beta and e_d must stay put."""
    beta, alpha, speed = 0.06, 0.03, 2.0
    preview = np.full(10, 0.1)
    x0 = np.array([0.0, -beta, 0.0, 0.2])
    for definition, heading in (('paper', -beta), ('slip_aware', 0.0)):
        m = prediction.ErrorModel('slip_aware', speed, 0.05, 0.05, 0.2, 10, 5, PARAMS,
                                  definition)
        x0[1] = heading
        affine = m.affine_terms(preview, alpha, beta, speed)
        states = m.condensed.predict(x0, np.zeros(5), affine)
        np.testing.assert_allclose(states[:, :3], np.tile([0.0, heading, 0.0], (10, 1)),
                                   atol=1e-12)
        np.testing.assert_allclose(m.reference(beta)[1], heading)
    paper = prediction.ErrorModel('paper', speed, 0.05, 0.05, 0.2, 10, 5, PARAMS, 'paper')
    x0[1] = -beta
    states = paper.condensed.predict(x0, np.zeros(5))
    # The paper model predicts a drift of v * beta = 0.12 m/s that does not happen.
    assert states[-1, 0] == pytest.approx(-speed * beta * 2.0)


def _circle_errors(state, radius, alpha, beta, course=None):
    """Return the errors on the circle; ``course``: the slip added to the heading."""
    course = beta if course is None else course
    x, y, theta, gamma = state
    e_d = radius - math.hypot(x, y - radius)
    theta_p = math.atan2(y - radius, x) + math.pi / 2
    e_h = wrap_angle(theta + course - theta_p)
    e_c = float(vehicle.steady_state_curvature(gamma, alpha, beta, PARAMS)) - 1.0 / radius
    return np.array([e_d, e_h, e_c])


def test_slip_aware_prediction_follows_the_nonlinear_vehicle_within_1mm_paper_off_by_10cm():
    """Over 2 s near a circle with slip, the linear models against the simulated errors."""
    radius, alpha, beta = 10.0, 0.03, 0.06
    gamma_star = float(vehicle.steady_articulation(1.0 / radius, alpha, beta, PARAMS))
    plan = np.array([0.2, 0.1, 0.0, -0.05, 0.0])
    held = np.concatenate((plan, np.zeros(5)))
    preview = np.full(10, 1.0 / radius)
    worst = {}
    for model, definition in (('slip_aware', 'slip_aware'), ('paper', 'paper')):
        course = beta if definition == 'slip_aware' else 0.0
        state = np.array([0.0, 0.05, -beta + 0.02, gamma_star - 0.05])
        m = prediction.ErrorModel(model, 2.0, alpha, beta, 0.2, 10, 5, PARAMS, definition,
                                  linearization_curvature=1.0 / radius)
        x0 = m.initial_state(_circle_errors(state, radius, alpha, beta, course), state[3])
        predicted = m.condensed.predict(x0, plan, m.affine_terms(preview, alpha, beta, 2.0))
        truth = []
        for u in held:
            state, _ = vehicle.integrate(state, 2.0, u, alpha, beta, 0.2, PARAMS)
            truth.append(_circle_errors(state, radius, alpha, beta, course))
        worst[model] = np.abs(predicted[:, :3] - np.array(truth)).max(axis=0)
    assert worst['slip_aware'].max() < 0.001, worst
    assert worst['paper'][0] > 0.1, worst


def test_predicted_poses_offset_along_the_left_normal():
    xy = np.array([[0.0, 0.0], [1.0, 0.0]])
    yaw = np.array([0.0, 0.0])
    errors = np.array([[0.5, 0.1, 0.0], [-0.2, 0.0, 0.0]])
    poses, heading = prediction.predicted_poses(xy, yaw, errors, beta_hat=0.05)
    np.testing.assert_allclose(poses, [[0.0, 0.5], [1.0, -0.2]])
    np.testing.assert_allclose(heading, [0.05, -0.05])
    _, body = prediction.predicted_poses(xy, yaw, errors, 0.05, 'paper')
    np.testing.assert_allclose(body, [0.1, 0.0])
    with pytest.raises(ValueError, match='shapes'):
        prediction.predicted_poses(xy, yaw, errors[:1])


def test_lag_model_is_the_exact_zero_order_hold_of_the_augmented_system():
    model = prediction.ErrorModel('slip_aware', 2.0, 0.03, 0.03, 0.2, 10, 5, PARAMS,
                                  actuator_time_constant=0.3)
    rate = prediction.RATE
    assert model.state_size == 5 and model.a[rate, rate] == pytest.approx(-1.0 / 0.3)
    block = np.zeros((6, 6))
    block[:5, :5] = model.a
    block[:5, 5] = model.b
    exact = scipy_expm(block * 0.2)
    np.testing.assert_allclose(model.a_d, exact[:5, :5], atol=1e-13)
    np.testing.assert_allclose(model.b_d, exact[:5, 5], atol=1e-13)
    # The actual rate, not the command, turns the hinge: one period of command 0.2 from rest.
    x1 = model.a_d @ np.zeros(5) + model.b_d * 0.2
    assert x1[prediction.RATE] == pytest.approx(0.2 * (1.0 - np.exp(-0.2 / 0.3)))
    assert x1[3] == pytest.approx(0.2 * (0.2 - 0.3 * (1.0 - np.exp(-0.2 / 0.3))))


def test_model_without_lag_keeps_the_paper_state():
    plain = prediction.ErrorModel('paper', 2.0, 0.01, 0.01, 0.2, 10, 5, PARAMS)
    lagless = prediction.ErrorModel('paper', 2.0, 0.01, 0.01, 0.2, 10, 5, PARAMS,
                                    actuator_time_constant=0.0)
    assert plain.state_size == 4
    assert np.array_equal(plain.a_d, lagless.a_d) and np.array_equal(plain.b_d, lagless.b_d)


def test_propagate_through_commands_equals_stepping_the_discrete_model():
    model = prediction.ErrorModel('slip_aware', 2.0, 0.03, 0.03, 0.2, 10, 5, PARAMS,
                                  actuator_time_constant=0.2)
    x0 = np.array([0.1, -0.02, 0.01, 0.05, 0.1])
    segments = [(0.05, 0.3), (0.12, -0.1)]
    expected = x0
    for duration, command in segments:
        a_d, b_d, _ = prediction.discretize(model.a, model.b, duration)
        expected = a_d @ expected + b_d * command
    np.testing.assert_allclose(model.propagate(x0, segments, 2.0, 0.03), expected,
                               atol=1e-15)


def test_propagate_applies_the_curvature_jumps_of_the_preview():
    model = prediction.ErrorModel('slip_aware', 2.0, 0.0, 0.0, 0.2, 10, 5, PARAMS)
    preview = [0.05, 0.07] + [0.07] * 8
    x0 = np.zeros(4)
    straight = model.propagate(x0, [(0.3, 0.0)], 2.0, 0.0)
    turning = model.propagate(x0, [(0.3, 0.0)], 2.0, 0.0, preview)
    assert straight[prediction.E_C] == 0.0
    assert turning[prediction.E_C] == pytest.approx(-0.02)
    # The jump at 0.2 s, then 0.1 s of v e_c in e_h.
    assert turning[prediction.E_H] == pytest.approx(-0.02 * 2.0 * 0.1)
