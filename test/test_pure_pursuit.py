"""Tests of the pure-pursuit baseline with the articulated inverse kinematics."""

import math

from lhd_smpc import vehicle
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
