"""Kinematics of the articulated vehicle with slip (paper eqs. 3-4, 6, 7, 9, 10, 14), no ROS."""

import math

from lhd_smpc.slip import slip_profile
from lhd_smpc.vehicle import (articulation_gain, curvature_sensitivity, GAMMA, integrate,
                              rear_pose, rk4_step, saturate_rate, Simulator, state_derivative,
                              steady_articulation, steady_articulation_closed_form,
                              steady_articulations, steady_state_curvature, THETA,
                              VehicleParams, X, Y, yaw_rate)
import numpy as np
import pytest

PARAMS = VehicleParams()


def random_states(rng, count):
    """Random states, speeds, rates and slips inside the paper's operating range."""
    state = np.column_stack((rng.uniform(-20, 20, count), rng.uniform(-20, 20, count),
                             rng.uniform(-math.pi, math.pi, count),
                             rng.uniform(-0.78, 0.78, count)))
    return (state, rng.uniform(0.1, 3.0, count), rng.uniform(-0.5, 0.5, count),
            rng.uniform(-0.09, 0.09, count), rng.uniform(-0.09, 0.09, count))


def rear_velocity(state, derivative, params):
    """Rear axle velocity from the time derivative of eqs. 3-4 (chain rule, by hand)."""
    theta_f = state[..., THETA]
    theta_r = theta_f - state[..., GAMMA]
    omega_f = derivative[..., THETA]
    omega_r = omega_f - derivative[..., GAMMA]
    vx = derivative[..., X] + params.l_f * np.sin(theta_f) * omega_f \
        + params.l_r * np.sin(theta_r) * omega_r
    vy = derivative[..., Y] - params.l_f * np.cos(theta_f) * omega_f \
        - params.l_r * np.cos(theta_r) * omega_r
    return vx, vy


@pytest.mark.parametrize('field, value', [
    ('l_f', 0.0), ('l_r', -0.8), ('gamma_rate_max', 0.0), ('speed', math.nan),
    ('l_f', math.inf), ('gamma_min', 0.9), ('gamma_max', 2.0)])
def test_params_refuse_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        VehicleParams(**{field: value})


def test_params_refuse_inverted_limits():
    with pytest.raises(ValueError, match='gamma_min'):
        VehicleParams(gamma_min=0.3, gamma_max=0.2)


def test_zero_slip_is_eq7():
    rng = np.random.default_rng(1)
    state, v, u, _, _ = random_states(rng, 200)
    derivative = state_derivative(state, v, u, 0.0, 0.0, PARAMS)
    theta, gamma = state[:, THETA], state[:, GAMMA]
    np.testing.assert_allclose(derivative[:, X], v * np.cos(theta), atol=1e-12)
    np.testing.assert_allclose(derivative[:, Y], v * np.sin(theta), atol=1e-12)
    eq7 = (v * np.sin(gamma) + PARAMS.l_r * u) / (PARAMS.l_f * np.cos(gamma) + PARAMS.l_r)
    np.testing.assert_allclose(derivative[:, THETA], eq7, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(derivative[:, GAMMA], u)


def test_yaw_rate_is_eq14_for_random_states():
    rng = np.random.default_rng(2)
    state, v, u, alpha, beta = random_states(rng, 500)
    gamma = state[:, GAMMA]
    eq14 = (v * np.sin(gamma + beta - alpha) + PARAMS.l_r * u * np.cos(alpha)) \
        / (PARAMS.l_f * np.cos(gamma - alpha) + PARAMS.l_r * np.cos(alpha))
    np.testing.assert_allclose(yaw_rate(gamma, v, u, alpha, beta, PARAMS), eq14, rtol=1e-12)
    derivative = state_derivative(state, v, u, alpha, beta, PARAMS)
    np.testing.assert_allclose(derivative[:, THETA], eq14, rtol=1e-12)
    # The scalar RK4 path uses the same right-hand side: one tiny step moves theta by eq. 14.
    for k in range(20):
        nxt, _ = rk4_step(state[k], v[k], u[k], alpha[k], beta[k], 1e-7, PARAMS)
        assert (nxt[THETA] - state[k, THETA]) / 1e-7 == pytest.approx(eq14[k], rel=1e-5,
                                                                      abs=1e-6)


def test_eq14_keeps_the_rear_axle_on_its_slip_line():
    """Eq. 14 is the yaw rate that makes the rear axle move at angle theta_r + alpha."""
    rng = np.random.default_rng(3)
    state, v, u, alpha, beta = random_states(rng, 500)
    derivative = state_derivative(state, v, u, alpha, beta, PARAMS)
    vx, vy = rear_velocity(state, derivative, PARAMS)
    course_r = state[:, THETA] - state[:, GAMMA] + alpha
    np.testing.assert_allclose(vx * np.sin(course_r) - vy * np.cos(course_r), 0.0, atol=1e-12)
    # ... and the rear axle moves forward when the front does.
    assert np.all(vx * np.cos(course_r) + vy * np.sin(course_r) > 0.0)


def test_rear_axle_has_no_side_slip_along_a_drive_eq6():
    sim = Simulator(PARAMS, state=(1.0, -2.0, 0.4, -0.2), dt=0.001)
    dt = 0.001
    rears = [sim.rear_pose()]
    for k in range(3000):
        sim.advance(0.4 * math.sin(0.004 * k), dt)
        rears.append(sim.rear_pose())
    rears = np.array(rears)
    vx = np.gradient(rears[:, 0], dt)[1:-1]
    vy = np.gradient(rears[:, 1], dt)[1:-1]
    theta_r = rears[1:-1, 2]
    speed = np.hypot(vx, vy)
    assert np.all(speed > 0.5)
    lateral = (vx * np.sin(theta_r) - vy * np.cos(theta_r)) / speed
    assert np.max(np.abs(lateral)) < 1e-4


def test_rear_pose_is_eqs_3_4():
    state = np.array([3.0, 4.0, 0.5, 0.3])
    x_r, y_r, theta_r = rear_pose(state, PARAMS)
    hinge = state[:2] - PARAMS.l_f * np.array((math.cos(0.5), math.sin(0.5)))
    rear = hinge - PARAMS.l_r * np.array((math.cos(0.2), math.sin(0.2)))
    assert (x_r, y_r, theta_r) == pytest.approx((rear[0], rear[1], 0.2))


def test_constant_articulation_closes_the_eq7_circle():
    gamma = 0.3
    radius = (PARAMS.l_f * math.cos(gamma) + PARAMS.l_r) / math.sin(gamma)
    speed = 2.0
    start = np.array([5.0, 1.0, 0.7, gamma])
    center = start[:2] + radius * np.array((-math.sin(0.7), math.cos(0.7)))
    period = 2.0 * math.pi * radius / speed
    state = start
    distances = []
    for _ in range(100):
        state, _ = integrate(state, speed, 0.0, 0.0, 0.0, period / 100, PARAMS)
        distances.append(np.hypot(*(state[:2] - center)))
    np.testing.assert_allclose(distances, radius, rtol=1e-9)
    np.testing.assert_allclose(state[:2], start[:2], atol=1e-8)
    assert state[THETA] == pytest.approx(0.7 + 2.0 * math.pi, abs=1e-9)


def test_constant_slip_circle_has_the_steady_state_curvature():
    gamma, alpha, beta = 0.25, 0.02, 0.06
    kappa = steady_state_curvature(gamma, alpha, beta, PARAMS)
    sim = Simulator(PARAMS, state=(0.0, 0.0, 0.0, gamma), speed=2.0,
                    slip=slip_profile({'type': 'constant', 'beta': beta, 'alpha': alpha}))
    points = []
    for _ in range(200):
        sim.advance(0.0, 0.05)
        points.append(sim.state[:2])
    points = np.array(points)
    # Fit a circle (algebraic least squares): x^2 + y^2 + D x + E y + F = 0.
    a = np.column_stack((points, np.ones(len(points))))
    d, e, f = np.linalg.lstsq(a, -(points ** 2).sum(axis=1), rcond=None)[0]
    radius = math.sqrt(d * d / 4 + e * e / 4 - f)
    assert 1.0 / radius == pytest.approx(kappa, rel=1e-6)
    # Slip changes the radius: against the no-slip circle of the same articulation.
    assert abs(kappa - steady_state_curvature(gamma, 0.0, 0.0, PARAMS)) > 0.01


@pytest.mark.parametrize('gamma, gamma_rate', [(0.0, 0.0), (0.3, 0.2), (-0.4, -0.3)])
def test_velocity_leads_heading_by_beta(gamma, gamma_rate):
    beta, alpha, dt = 0.05, 0.03, 1e-4
    state = np.array([0.0, 0.0, 0.8, gamma])
    nxt, _ = rk4_step(state, 2.0, gamma_rate, alpha, beta, dt, PARAMS)
    mid_heading = 0.5 * (state[THETA] + nxt[THETA])
    course = math.atan2(nxt[Y] - state[Y], nxt[X] - state[X])
    assert course - mid_heading == pytest.approx(beta, abs=1e-6)


def test_straight_drive_with_slip_crabs_at_beta():
    state, _ = integrate((0.0, 0.0, 0.3, 0.0), 2.0, 0.0, 0.04, 0.04, 10.0, PARAMS)
    assert state[THETA] == pytest.approx(0.3, abs=1e-12)
    assert math.atan2(state[Y], state[X]) == pytest.approx(0.34, abs=1e-12)
    assert math.hypot(state[X], state[Y]) == pytest.approx(20.0, rel=1e-12)


@pytest.mark.parametrize('gamma0, rate', [(-0.3, 0.25), (0.5, 0.3)])
def test_rk4_converges_at_fourth_order(gamma0, rate):
    """Second case: gamma hits gamma_max mid-drive, inside a step, at every dt."""
    start = np.array([0.0, 0.0, 0.1, gamma0])
    args = (2.0, rate, 0.03, 0.07, 2.0, PARAMS)
    reference, _ = integrate(start, *args, dt=2.0 / 4096)
    errors = []
    for steps in (10, 20, 40, 80):
        state, _ = integrate(start, *args, dt=2.0 / steps)
        errors.append(np.linalg.norm(state - reference))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7) and np.all(orders < 4.3), orders


def test_rate_and_articulation_saturate():
    state = np.array([0.0, 0.0, 0.0, 0.7])
    nxt, applied = rk4_step(state, 2.0, 3.0, 0.0, 0.0, 0.01, PARAMS)
    assert applied == pytest.approx(PARAMS.gamma_rate_max)
    assert nxt[GAMMA] == pytest.approx(0.705)
    state, mean = integrate(state, 2.0, 0.5, 0.0, 0.0, 1.0, PARAMS)
    assert state[GAMMA] == PARAMS.gamma_max
    assert mean == pytest.approx((PARAMS.gamma_max - 0.7) / 1.0)
    state, _ = integrate(state, 2.0, -5.0, 0.0, 0.0, 10.0, PARAMS)
    assert state[GAMMA] == PARAMS.gamma_min
    assert saturate_rate(PARAMS.gamma_min, -0.1, 0.01, PARAMS) == 0.0
    assert saturate_rate(PARAMS.gamma_min, 0.1, 0.01, PARAMS) == 0.1


def test_steady_state_helpers_are_consistent():
    rng = np.random.default_rng(4)
    gamma = rng.uniform(-0.7, 0.7, 50)
    alpha, beta = rng.uniform(0, 0.09, 50), rng.uniform(0, 0.09, 50)
    h = 1e-6
    numeric = (steady_state_curvature(gamma + h, alpha, beta, PARAMS)
               - steady_state_curvature(gamma - h, alpha, beta, PARAMS)) / (2 * h)
    np.testing.assert_allclose(curvature_sensitivity(gamma, alpha, beta, PARAMS), numeric,
                               rtol=1e-6)
    kappa = steady_state_curvature(gamma, alpha, beta, PARAMS)
    np.testing.assert_allclose(steady_articulation(kappa, alpha, beta, PARAMS), gamma,
                               atol=1e-10)
    gain = (yaw_rate(gamma, 2.0, 0.1, alpha, beta, PARAMS)
            - yaw_rate(gamma, 2.0, 0.0, alpha, beta, PARAMS)) / 0.1
    np.testing.assert_allclose(articulation_gain(gamma, alpha, PARAMS), gain, rtol=1e-10)


def test_simulator_matches_integrate_and_tracks_time_and_distance():
    profile = slip_profile({'type': 'constant', 'beta': 0.03, 'alpha': 0.01})
    sim = Simulator(PARAMS, state=(1.0, 2.0, 0.3, 0.1), speed=1.5, slip=profile, dt=0.01)
    applied = sim.advance(0.2, 0.2)
    expected, mean = integrate((1.0, 2.0, 0.3, 0.1), 1.5, 0.2, 0.01, 0.03, 0.2, PARAMS, dt=0.01)
    np.testing.assert_allclose(sim.state, expected, rtol=0, atol=1e-15)
    assert applied == mean == pytest.approx(0.2)
    assert sim.time == pytest.approx(0.2) and sim.distance == pytest.approx(0.3)
    assert (sim.alpha, sim.beta) == (0.01, 0.03)
    assert sim.gamma_rate == pytest.approx(0.2)
    assert sim.yaw_rate() == pytest.approx(float(yaw_rate(expected[GAMMA], 1.5, 0.2, 0.01,
                                                          0.03, PARAMS)))


def test_simulator_applies_a_time_profile_at_the_right_time():
    profile = slip_profile({'type': 'piecewise_time', 'times': [0.0, 1.0], 'beta': [0.0, 0.05]})
    sim = Simulator(PARAMS, state=(0.0, 0.0, 0.0, 0.0), speed=2.0, slip=profile)
    sim.advance(0.0, 1.0)
    assert sim.state[Y] == pytest.approx(0.0, abs=1e-12) and sim.beta == 0.05
    sim.advance(0.0, 1.0)
    # Second second crabs at beta = 0.05 (alpha = beta: no turn).
    assert sim.state[Y] == pytest.approx(2.0 * math.sin(0.05), rel=1e-9)
    assert sim.state[THETA] == pytest.approx(0.0, abs=1e-12)


def test_simulator_applies_a_distance_profile_by_distance():
    profile = slip_profile({'type': 'piecewise_distance', 'distances': [0.0, 3.0],
                            'beta': [0.0, 0.05]})
    sim = Simulator(PARAMS, state=(0.0, 0.0, 0.0, 0.0), speed=1.0, slip=profile)
    sim.advance(0.0, 2.9)
    assert sim.beta == 0.0
    sim.speed = 3.0
    sim.advance(0.0, 0.1)
    assert sim.distance == pytest.approx(3.2) and sim.beta == 0.05


def test_simulator_refuses_non_finite_input_and_keeps_its_state():
    sim = Simulator(PARAMS, state=(1.0, 2.0, 0.3, 0.1))
    before = sim.state
    for rate, duration in ((math.nan, 0.2), (math.inf, 0.2), (0.1, math.nan), (0.1, -1.0)):
        with pytest.raises(ValueError):
            sim.advance(rate, duration)
    np.testing.assert_array_equal(sim.state, before)
    assert sim.time == 0.0
    with pytest.raises(ValueError, match='state'):
        Simulator(PARAMS, state=(0.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match='speed'):
        Simulator(PARAMS, speed=math.nan)
    with pytest.raises(ValueError, match='slip'):
        Simulator(PARAMS, slip=0.03)


def test_simulator_switches_exactly_on_a_step_boundary_after_many_periods():
    profile = slip_profile({'type': 'piecewise_time', 'times': [0.0, 50.0], 'beta': [0.0, 0.05]})
    sim = Simulator(PARAMS, state=(0.0, 0.0, 0.0, 0.0), speed=2.0, slip=profile)
    for _ in range(250):
        sim.advance(0.0, 0.2)
    assert sim.time == pytest.approx(50.0) and sim.state[Y] == 0.0
    assert sim.beta == 0.05  # the slip acting from now on
    sim.advance(0.0, 0.2)
    assert sim.state[Y] == pytest.approx(0.4 * math.sin(0.05), rel=1e-9)


def test_simulator_crabs_only_on_a_wet_patch():
    profile = slip_profile({'type': 'regions', 'boxes': [2.0, -1.0, 4.0, 1.0], 'beta': [0.05]})
    sim = Simulator(PARAMS, state=(0.0, 0.0, 0.0, 0.0), speed=2.0, slip=profile, dt=0.001)
    sim.advance(0.0, 0.9)
    assert sim.state[Y] == 0.0 and sim.beta == 0.0
    sim.advance(0.0, 1.0)
    assert sim.beta == 0.05
    sim.advance(0.0, 2.0)
    # Across the 2 m patch at course angle beta, then straight again: offset 2 tan(beta),
    # give or take one 2 mm step at each edge.
    assert sim.state[Y] == pytest.approx(2.0 * math.tan(0.05), abs=2e-4)
    assert sim.beta == 0.0 and sim.state[THETA] == 0.0


def test_simulator_asks_a_held_profile_less_often_with_the_same_result():
    # A piecewise profile tells how long its slip holds; wrapped in a plain function it is
    # called every integration step. Both drives must agree to the last bit.
    for spec in ({'type': 'piecewise_time', 'times': [0.0, 0.35, 1.0], 'beta': [0.01, 0.05, 0.0],
                  'alpha': [0.02, 0.0, 0.03]},
                 {'type': 'piecewise_distance', 'distances': [0.0, 1.3], 'beta': [0.0, 0.04]},
                 {'type': 'constant', 'beta': [0.03]}):
        profile = slip_profile(spec)
        held = Simulator(PARAMS, state=(1.0, 2.0, 0.3, 0.7), speed=2.0, slip=profile)
        plain = Simulator(PARAMS, state=(1.0, 2.0, 0.3, 0.7), speed=2.0,
                          slip=lambda t, x, y, distance: profile(t, x, y, distance))
        for rate, duration in ((0.5, 0.2), (0.3, 0.45), (-0.5, 0.2), (0.0, 0.2), (0.5, 1.0),
                               (-0.5, 3.3)):
            assert held.advance(rate, duration) == plain.advance(rate, duration)
            np.testing.assert_array_equal(held.state, plain.state)
            assert (held.time, held.distance, held.gamma_rate, held.alpha, held.beta) == \
                (plain.time, plain.distance, plain.gamma_rate, plain.alpha, plain.beta)


@pytest.mark.parametrize('alpha, beta', [(0.0, 0.0), (0.01, 0.02), (0.065, 0.065)])
def test_an_unreachable_curvature_gives_the_sharpest_steady_turn(alpha, beta):
    params = VehicleParams()
    grid = np.linspace(-3.0, 3.0, 600_001)
    turns = steady_state_curvature(grid, alpha, beta, params)
    for sign in (1.0, -1.0):
        sharpest = grid[np.argmax(sign * turns)]
        kappa = sign * np.array([2.5, 5.0, 1e6])
        for solve in (steady_articulation, steady_articulation_closed_form):
            gamma = solve(kappa, alpha, beta, params)
            np.testing.assert_allclose(gamma, sharpest, atol=1e-4)
            assert float(solve(float(kappa[1]), alpha, beta, params)) == \
                pytest.approx(sharpest, abs=1e-4)
        # Below the sharpest turn both still give the root (the branch through 0).
        reachable = 0.95 * sign * np.max(sign * turns)
        gamma = steady_articulation_closed_form(reachable, alpha, beta, params)
        assert float(steady_state_curvature(gamma, alpha, beta, params)) == \
            pytest.approx(reachable, abs=1e-12)


def _closed_form_in_numpy(kappa, alpha, beta, params):
    """Return the closed form of steady_articulations, written out in numpy for the check."""
    kappa, alpha, beta = np.broadcast_arrays(np.asarray(kappa, dtype=float),
                                             np.asarray(alpha, dtype=float),
                                             np.asarray(beta, dtype=float))
    a = 1.0 - kappa * params.l_f * np.sin(beta)
    b = kappa * params.l_f * np.cos(beta)
    ratio = kappa * params.l_r * np.cos(alpha) / np.hypot(a, b)
    root = np.arctan2(b, a) + np.arcsin(np.clip(ratio, -1.0, 1.0))
    sharpest = np.arccos(np.clip(-params.l_f * np.cos(beta) / (params.l_r * np.cos(alpha)),
                                 -1.0, 1.0))
    return np.where(np.abs(ratio) <= 1.0, root, np.sign(kappa) * sharpest) - (beta - alpha)


@pytest.mark.parametrize('alpha, beta', [(0.0, 0.0), (0.01, 0.02), (0.065, -0.03)])
def test_steady_articulations_of_a_list_are_the_closed_form_out_of_reach_too(alpha, beta):
    params = VehicleParams()
    curvatures = np.concatenate((np.linspace(-1.5, 1.5, 31), [5.0, -5.0, 1e6]))
    listed = steady_articulations(curvatures.tolist(), alpha, beta, params)
    assert isinstance(listed, list) and all(type(value) is float for value in listed)
    expected = _closed_form_in_numpy(curvatures, alpha, beta, params)
    np.testing.assert_allclose(listed, expected, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(listed[:31], steady_articulation(curvatures[:31], alpha, beta,
                                                                params), rtol=0.0, atol=1e-12)
    # The root where there is one; out of reach the sharpest steady turn of that sign (its
    # value: test_an_unreachable_curvature_gives_the_sharpest_steady_turn).
    turns = steady_state_curvature(np.array(listed), alpha, beta, params)
    np.testing.assert_allclose(turns[:31], curvatures[:31], rtol=0.0, atol=1e-12)
    assert listed[31] == listed[33] == pytest.approx(-listed[32] - 2.0 * (beta - alpha),
                                                     abs=1e-15)
    assert math.isnan(steady_articulations([math.nan], alpha, beta, params)[0])
    # Slips given as arrays are broadcast with the curvatures.
    alphas = alpha + np.array([0.0, 0.01, -0.02])
    broadcast = steady_articulation_closed_form(curvatures[[0, 15, 32]], alphas, beta, params)
    np.testing.assert_allclose(
        broadcast, _closed_form_in_numpy(curvatures[[0, 15, 32]], alphas, beta, params),
        rtol=0.0, atol=1e-15)
