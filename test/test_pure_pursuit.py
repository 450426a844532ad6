"""Tests of the pure-pursuit baseline with the articulated inverse kinematics."""

import math

from lhd_smpc import vehicle
from lhd_smpc.actuator import ActuatorParams
from lhd_smpc.pure_pursuit import lookahead_point, PurePursuit, PurePursuitSettings
import numpy as np
import pytest

PARAMS = vehicle.VehicleParams()


def test_lookahead_point_is_on_the_polyline_at_the_distance():
    line = np.column_stack((np.arange(0.0, 4.1, 0.4), np.zeros(11)))
    point = lookahead_point((0.0, 1.0), line, 2.0)
    assert math.hypot(point[0], point[1] - 1.0) == pytest.approx(2.0)
    assert point[1] == 0.0 and point[0] == pytest.approx(math.sqrt(3.0))
    # All inside the circle: the last point; all outside: the nearest point.
    np.testing.assert_array_equal(lookahead_point((0.0, 0.0), line, 10.0), line[-1])
    np.testing.assert_array_equal(lookahead_point((1.2, 5.0), line, 2.0), line[3])
    with pytest.raises(ValueError, match='reference_xy'):
        lookahead_point((0.0, 0.0), np.zeros((0, 2)), 1.0)


def test_target_articulation_is_the_steady_articulation_of_the_pursuit_arc():
    pursuit = PurePursuit(PurePursuitSettings(lookahead=2.0, pursuit_gain=1.0), PARAMS)
    # A point 2 m ahead and 0.4 m to the left of the course.
    target = np.array([[math.sqrt(4.0 - 0.16), 0.4]])
    result = pursuit.step((0.0, 0.0, -0.05), 0.0, target, alpha_hat=0.02, beta_hat=0.05)
    eta = math.atan2(0.4, math.sqrt(4.0 - 0.16))
    assert result.curvature == pytest.approx(2.0 * math.sin(eta) / 2.0)
    assert result.gamma_target == pytest.approx(
        float(vehicle.steady_articulation(result.curvature, 0.02, 0.05, PARAMS)))
    assert result.u == pytest.approx(result.gamma_target)      # gain 1, gamma 0, unsaturated


def test_command_saturates_at_the_rate_and_articulation_bounds():
    pursuit = PurePursuit(PurePursuitSettings(lookahead=1.0, pursuit_gain=10.0), PARAMS)
    behind_left = np.array([[-0.5, 0.8]])
    result = pursuit.step((0.0, 0.0, 0.0), 0.0, behind_left)
    assert result.saturated and result.u == pytest.approx(PARAMS.gamma_rate_max)
    assert result.gamma_target == pytest.approx(PARAMS.gamma_max)
    at_bound = pursuit.step((0.0, 0.0, 0.0), PARAMS.gamma_max, behind_left)
    assert at_bound.u == 0.0
    with pytest.raises(ValueError, match='finite'):
        pursuit.step((0.0, math.nan, 0.0), 0.0, behind_left)


@pytest.mark.parametrize('field', ['lookahead', 'pursuit_gain', 'control_period'])
def test_settings_refuse_non_positive_values(field):
    with pytest.raises(ValueError, match=field):
        PurePursuitSettings(**{field: 0.0})


def test_closed_loop_on_a_line_removes_a_1m_offset():
    pursuit = PurePursuit(PurePursuitSettings(), PARAMS)
    state = np.array([0.0, 1.0, 0.0, 0.0])
    for _ in range(150):
        preview = np.column_stack((state[0] + 0.4 * np.arange(11), np.zeros(11)))
        result = pursuit.step(state[:3], state[3], preview)
        state, _ = vehicle.integrate(state, 2.0, result.u, 0.0, 0.0, 0.2, PARAMS)
    assert abs(state[1]) < 0.01 and abs(state[2]) < 0.01


def test_closed_loop_on_a_circle_with_known_slip_has_under_5mm_steady_offset():
    radius, alpha, beta = 10.0, 0.03, 0.06
    pursuit = PurePursuit(PurePursuitSettings(), PARAMS)
    state = np.zeros(4)
    lateral = []
    for _ in range(250):
        x, y = state[:2]
        phase = math.atan2(y - radius, x)
        angles = phase + 0.04 * np.arange(11)
        preview = np.column_stack((radius * np.cos(angles), radius + radius * np.sin(angles)))
        result = pursuit.step(state[:3], state[3], preview, alpha, beta)
        state, _ = vehicle.integrate(state, 2.0, result.u, alpha, beta, 0.2, PARAMS)
        lateral.append(radius - math.hypot(state[0], state[1] - radius))
    assert abs(np.mean(lateral[-50:])) < 0.005, np.mean(lateral[-50:])


@pytest.mark.parametrize('kwargs, match', [({'beta_hat': math.pi / 2}, 'beta_hat'),
                                           ({'alpha_hat': -1.5}, 'alpha_hat'),
                                           ({'gamma': math.nan}, 'finite')])
def test_step_refuses_non_finite_or_implausible_input(kwargs, match):
    args = {'pose': (0.0, 0.1, 0.0), 'gamma': 0.0,
            'reference_xy': np.column_stack((np.arange(10.0), np.zeros(10)))}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        PurePursuit().step(**args)


def test_in_reverse_the_target_is_pursued_from_the_rear_axle():
    params = vehicle.VehicleParams()
    pursuit = PurePursuit(PurePursuitSettings(lookahead=2.0, pursuit_gain=1e3), params)
    # Heading +x, reversing along -x; the path runs 1 m to the vehicle's left (+y) side.
    preview = np.column_stack((np.linspace(0.0, -6.0, 13), np.full(13, 1.0)))
    result = pursuit.step((0.0, 1.0, 0.0), 0.0, preview, speed=-1.0)
    # Rear axle at x = -1.4 on the path: it pursues straight on, no articulation.
    assert result.gamma_target == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(result.lookahead_point, [-3.4, 1.0], atol=1e-9)
    # The path 0.3 m to the left: backing towards +y needs theta_r below 0, a positive
    # articulation (gamma = theta_f - theta_r), the curvature along the rear heading positive.
    result = pursuit.step((0.0, 0.7, 0.0), 0.0, preview, speed=-1.0)
    assert result.gamma_target > 0.01 and result.curvature > 0.0
    assert result.lookahead_point[0] < -3.0, 'the point is 2 m from the rear axle'
    # The rear axle's arc: sin(gamma) / (l_r cos(gamma) + l_f) is the curvature pursued.
    free = PurePursuit(PurePursuitSettings(lookahead=2.0, pursuit_gain=1e3),
                       vehicle.VehicleParams(gamma_min=-1.5, gamma_max=1.5))
    result = free.step((0.0, 0.9, 0.0), 0.0, preview, speed=-1.0)
    gamma = result.gamma_target
    assert math.sin(gamma) / (0.8 * math.cos(gamma) + 0.6) == pytest.approx(result.curvature)


def test_pure_pursuit_told_nothing_uses_the_actuator_it_identifies():
    # Pure pursuit takes the measured rates and fits the lag and dead time of its own
    # commands (the switching MPC's identification), then predicts through them.
    rng = np.random.default_rng(4)
    sim = vehicle.Simulator(actuator=ActuatorParams(0.3, 0.1))
    pursuit = PurePursuit(PurePursuitSettings(), PARAMS)
    fixed = PurePursuit(PurePursuitSettings(actuator_identification=False), PARAMS)
    line = np.column_stack((np.arange(0.0, 4.1, 0.4), np.zeros(11)))
    for k in range(60):
        now = 0.2 * k
        pursuit.step((0.0, 0.05 * rng.standard_normal(), 0.0), 0.0, line, now=now)
        fixed.step((0.0, 0.0, 0.0), 0.0, line, now=now)
        pursuit.after_step(now)  # the fits, once the commands are out
        fixed.after_step(now)
        u = pursuit.compensation.buffer.value_at(now)
        for _ in range(4):
            rate = sim.advance(u, 0.05)
            pursuit.observe_rate(sim.time, rate, sim.state[3])
            fixed.observe_rate(sim.time, rate, sim.state[3])
    used = pursuit.compensation.params
    assert used.time_constant == pytest.approx(0.3, abs=1e-3)
    assert used.delay == pytest.approx(0.1, abs=1e-9)
    assert fixed.compensation.params == ActuatorParams()
    assert pursuit.identifier.estimate is not None
