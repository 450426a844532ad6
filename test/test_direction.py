"""Direction of travel without ROS: segments, cusps, reverse error coordinates and the loop."""

import math

from lhd_smpc.direction import (FORWARD, heading_curvature, passed_segment_end, REVERSE,
                                RouteTracker, segment_path, split_route)
from lhd_smpc.metrics import summarize
from lhd_smpc.path import curvature_from_poses
from lhd_smpc.prediction import ErrorModel
from lhd_smpc.tools.benchmarks import drive
from lhd_smpc.vehicle import Simulator, VehicleParams
import numpy as np
import pytest

RADIUS = drive.ARC_RADIUS


def reverse_arc(spacing=0.1):
    """Return the issue's route driven in reverse (lhd_smpc.tools.benchmarks.drive)."""
    return drive.reverse_arc_poses(spacing)


def out_and_back():
    """Forward 10 m along +x, reverse 6 m back, forward 8 m again: two cusps."""
    out = np.column_stack((np.arange(0.0, 10.01, 0.5), np.zeros(21)))
    back = out[-2:7:-1]
    again = np.column_stack((np.arange(4.5, 12.01, 0.5), np.zeros(16)))
    xy = np.vstack((out, back, again))
    return xy, np.zeros(len(xy))


def test_split_route_cuts_at_the_cusps_and_the_segments_share_the_cusp_pose():
    xy, yaw = out_and_back()
    segments = split_route(xy, yaw)
    assert [segment.direction for segment in segments] == [FORWARD, REVERSE, FORWARD]
    np.testing.assert_array_equal(segments[0].xy[-1], [10.0, 0.0])
    np.testing.assert_array_equal(segments[1].xy[0], [10.0, 0.0])
    np.testing.assert_array_equal(segments[1].xy[-1], [4.0, 0.0])
    np.testing.assert_array_equal(segments[2].xy[0], [4.0, 0.0])
    assert len(split_route(*reverse_arc())) == 1
    with pytest.raises(ValueError, match='at least two distinct poses'):
        split_route([[1.0, 1.0], [1.0, 1.0]], [0.0, 0.0])


def test_split_route_refuses_mismatched_poses_naming_them():
    with pytest.raises(ValueError, match=r'xy, yaw: expected shapes \(N, 2\) and \(N,\)'):
        split_route(np.zeros((4, 2)), np.zeros(3))
    with pytest.raises(ValueError, match='at least two distinct poses'):
        split_route(np.zeros((3, 2)), np.zeros(3))


def test_a_reverse_segment_runs_along_the_vehicle_heading_and_its_preview_curvature_too():
    xy, yaw = reverse_arc()
    segment, = split_route(xy, yaw)
    path, reason = segment_path(segment)
    assert segment.direction == REVERSE and 'reverse' in reason
    # sigma runs along the heading, from the arc's end back to the start of the straight.
    np.testing.assert_allclose(path.position(path.length), [0.0, 0.0], atol=1e-9)
    assert path.heading(path.length) == pytest.approx(math.pi)
    # Along the heading the arc turns right: dpsi/dsigma = -1/R.
    assert path.curvature(3.0) == pytest.approx(-1.0 / RADIUS, rel=1e-3)
    arc = slice(150, 161)  # eleven poses in travel order on the arc, as a preview
    np.testing.assert_allclose(heading_curvature(xy[arc], yaw[arc]), -1.0 / RADIUS, rtol=1e-6)
    np.testing.assert_allclose(curvature_from_poses(xy[arc], yaw[arc]), 1.0 / RADIUS,
                               rtol=1e-6)
    # A preview clamped at the cusp (coincident poses) keeps the sign of the reverse run.
    clamped = np.vstack((xy[arc], xy[arc][-1:]))
    assert heading_curvature(clamped, np.append(yaw[arc], yaw[arc][-1]))[-1] < 0.0


def test_reverse_error_coordinates_are_those_of_the_vehicle_heading():
    xy, yaw = reverse_arc()
    route = RouteTracker(xy, yaw, VehicleParams())
    # At x = 5 on the straight, 0.2 m to the vehicle's left (heading -x: left is -y), body
    # 0.05 rad left of the heading (pi + 0.05), articulation 0.
    errors = route.update(5.0, -0.2, math.pi + 0.05, 0.0, speed=-1.5)
    assert route.direction == REVERSE
    assert errors.e_d == pytest.approx(0.2, abs=1e-9)
    assert errors.e_h == pytest.approx(0.05, abs=1e-9)
    # The preview runs in the travel direction (+x) at v T_s and its headings point back.
    _, preview, heading, _ = route.preview(-1.5, 0.2, 10, 2.0, 0.05)
    np.testing.assert_allclose(preview[:, 0], 5.0 + 0.3 * np.arange(11), atol=1e-6)
    np.testing.assert_allclose(np.abs(heading), math.pi, atol=1e-9)
    # Stopped, it previews at preview_speed in the segment's direction.
    _, stopped, _, _ = route.preview(0.0, 0.2, 10, 2.0, 0.05)
    assert stopped[-1, 0] == pytest.approx(9.0, abs=1e-6)


@pytest.mark.parametrize('curvature', [0.0, -1.0 / RADIUS])
def test_reverse_error_model_follows_the_nonlinear_vehicle(curvature):
    """The linear model with v < 0 against eqs. 9-14 integrated (no slip), step by step."""
    params = VehicleParams()
    speed, period, steps = -1.5, 0.2, 10
    xy, yaw = reverse_arc(0.05)
    if curvature == 0.0:
        xy, yaw = xy[:190], yaw[:190]
    route = RouteTracker(xy, yaw, params, definition='paper')
    path = route.path
    start = 18.0 if curvature else path.length - 1.0  # 3 m of travel on the arc or straight
    gamma_star = math.asin(curvature * params.wheelbase) if curvature else 0.0
    point, heading = path.position(start), path.heading(start)
    normal = np.array([-math.sin(heading), math.cos(heading)])
    state = (*(point + 0.1 * normal), heading + 0.03, gamma_star + 0.02)
    if curvature:  # the arc: start on it, so that the whole run stays on it
        route.update(*state, speed=speed)
    sim = Simulator(params, state=state, speed=speed, dt=0.01)
    inputs = 0.1 * np.sin(np.arange(steps))
    model = ErrorModel('slip_aware', speed, 0.0, 0.0, period, steps, steps, params,
                       'paper', curvature)
    first = route.update(*sim.state, speed=speed)
    predicted = model.condensed.predict(model.initial_state(first.as_array(), sim.state[3]),
                                        inputs)
    wrong = ErrorModel('slip_aware', -speed, 0.0, 0.0, period, steps, steps, params, 'paper',
                       curvature).condensed.predict(
        model.initial_state(first.as_array(), sim.state[3]), inputs)
    measured = []
    for u in inputs:
        sim.advance(u, period)
        measured.append(route.update(*sim.state, speed=speed).as_array())
    measured = np.array(measured)
    assert route.direction == REVERSE
    np.testing.assert_allclose(measured[:, 0], predicted[:, 0], atol=5e-3)
    np.testing.assert_allclose(measured[:, 1], predicted[:, 1], atol=5e-3)
    np.testing.assert_allclose(measured[:, 2], predicted[:, 2], atol=5e-3)
    assert np.abs(measured[:, 0] - wrong[:, 0]).max() > 0.1, 'the sign of v matters'


def test_the_route_moves_on_at_a_cusp_only_when_stopped_near_it_or_past_it():
    xy, yaw = out_and_back()
    route = RouteTracker(xy, yaw, cusp_tolerance=0.3, stop_speed=0.05)
    route.update(9.0, 0.0, 0.0, 0.0, speed=1.0)
    _, preview, _, _ = route.preview(2.0, 0.2, 10, 2.0, 0.05)
    assert preview[:, 0].max() == pytest.approx(10.0), 'the preview stops at the cusp'
    route.update(9.6, 0.0, 0.0, 0.0, speed=0.0)
    assert route.index == 0, '0.4 m short of the cusp'
    route.update(9.8, 0.0, 0.0, 0.0, speed=0.3)
    assert route.index == 0, 'near but still moving'
    errors = route.update(9.8, 0.1, 0.0, 0.0, speed=0.0)
    assert route.index == 1 and route.direction == REVERSE
    assert errors.s == pytest.approx(route.path.length - 0.2, abs=1e-6)
    assert errors.e_d == pytest.approx(0.1, abs=1e-9)  # left of the vehicle: +y
    _, preview, _, _ = route.preview(-1.0, 0.2, 10, 2.0, 0.05)
    assert preview[:, 0].min() >= 4.0 - 1e-9, 'nor past the second cusp'
    route.update(3.9, 0.0, 0.0, 0.0, speed=-0.5)  # overshot the cusp while moving
    assert route.index == 2 and route.direction == FORWARD
    assert not route.goal_reached
    route.update(12.05, 0.0, 0.0, 0.0, speed=1.0)
    assert route.goal_reached


def test_passed_segment_end_in_reverse_is_beyond_sigma_zero():
    xy, yaw = reverse_arc()
    path, _ = segment_path(split_route(xy, yaw)[0])
    assert not passed_segment_end(path, REVERSE, 0.5, 21.5, 11.6)
    end = path.position(0.0)
    assert passed_segment_end(path, REVERSE, 0.0, end[0] + 0.1, end[1] + 0.2)
    assert not passed_segment_end(path, REVERSE, 0.0, end[0] + 0.1, end[1] - 0.2)


def test_reverse_at_1_5_m_s_along_the_arc_meets_the_issue_targets():
    result, rms, worst = drive.reverse_arc()
    assert result.goal_reached_at is not None, 'the end of the route is reached'
    assert result.goal_reached_at == pytest.approx(28.8 / 1.5, abs=0.5)
    assert rms <= 0.05
    assert worst <= 0.15
    metrics = summarize(result.trace, settle_time=0.0)
    assert metrics['gamma_violations'] == 0 and metrics['non_finite_commands'] == 0
    # The EKF (eqs. 9-14 with the signed speed) estimates the slip in reverse too: away from
    # the start and the 0.02 -> 0.04 rad step at 8 s.
    trace = result.trace
    settled = (trace.t > 3.0) & (np.abs(trace.t - 8.0) > 3.0) & (trace.t < result.goal_reached_at)
    assert np.sqrt(np.mean((trace.beta_hat - trace.beta)[settled] ** 2)) < 0.006


def test_reverse_pure_pursuit_pursues_from_the_leading_rear_axle():
    result, _, worst = drive.reverse_arc('pure_pursuit')
    assert result.goal_reached_at is not None
    assert worst < 0.2, 'from the front axle it leaves the arc by metres'
