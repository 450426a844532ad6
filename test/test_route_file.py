"""Route files without ROS: loading, bad input, smoothing within the articulation, the cycle."""

import math

from lhd_smpc.direction import segment_path, split_route
from lhd_smpc.route_file import curvature_limit, load_route_file, route_poses
from lhd_smpc.tools.benchmarks import drive
from lhd_smpc.vehicle import VehicleParams
import numpy as np
import pytest


def test_csv_and_yaml_routes_load_the_same_waypoints(tmp_path):
    csv_file = tmp_path / 'route.csv'
    csv_file.write_text('# comment\nx, y, direction\n0, 0, forward\n10, 0, reverse\n'
                        '\n4, 0, Forward\n')
    yaml_file = tmp_path / 'route.yaml'
    yaml_file.write_text('waypoints:\n  - [0, 0, forward]\n  - {x: 10, y: 0, direction: '
                         'reverse}\n  - [4, 0, forward]\n')
    for name in (csv_file, yaml_file):
        points, directions = load_route_file(name)
        np.testing.assert_array_equal(points, [[0, 0], [10, 0], [4, 0]])
        np.testing.assert_array_equal(directions, [1, -1, 1])


@pytest.mark.parametrize('text, suffix, match', [
    (None, '.csv', "cannot read .*missing.csv'"),
    ('0, 0, forward\n1, 0, backwards\n', '.csv',
     "waypoint 2: direction 'backwards' is not forward or reverse"),
    ('0, 0, forward\n', '.csv', r'1 waypoint\(s\) .* needs at least 2'),
    ('0, 0, forward\n1, zero, forward\n', '.csv', "waypoint 2: y 'zero' is not a number"),
    ('0, 0\n', '.csv', 'line 1: expected x, y, direction'),
    ('0, 0, forward\n0, 0, forward\n', '.csv', 'waypoint 2 repeats the one before it'),
    ('points: []\n', '.yaml', 'no list "waypoints"'),
    ('waypoints: [\n', '.yaml', 'is not YAML'),
    ('waypoints:\n  - [0, 0, forward]\n  - [.nan, 1, forward]\n', '.yaml',
     'waypoint 2: x must be finite'),
    ('waypoints:\n  - [0, 0]\n  - [1, 0, forward]\n', '.yaml', r'waypoint 1: expected \[x, y'),
])
def test_bad_route_files_are_refused_naming_the_problem(tmp_path, text, suffix, match):
    name = tmp_path / f'missing{suffix}'
    if text is not None:
        name = tmp_path / f'route{suffix}'
        name.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_route_file(name)


def test_a_route_of_two_waypoints_is_their_straight_line():
    route = route_poses(np.array([[0.0, 0.0], [0.0, -3.0]]), [-1, -1], VehicleParams())
    np.testing.assert_allclose(route.xy[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(route.xy[[0, -1], 1], [0.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(route.yaw, math.pi / 2, atol=1e-12)  # reverse: heading against
    assert route.directions == (-1,) and route.lengths == pytest.approx((3.0,))
    assert route.max_curvature == pytest.approx(0.0, abs=1e-9) and len(route.cusps) == 0


def test_smoothing_keeps_the_route_within_the_articulation_and_the_cusp_heading_shared():
    params = VehicleParams()
    limit = curvature_limit(params)
    assert limit == pytest.approx(0.8 * math.sin(0.785) / (0.6 * math.cos(0.785) + 0.8))
    # Forward to (6, 0), a cusp, then reverse back round a right-angle corner of waypoints
    # 1.5 m apart: more than the articulation gives, until smoothed.
    corner = np.array([[0, 0], [2, 0], [4, 0], [6, 0], [4, 0.4], [3, 1], [1.5, 1], [0, 1],
                       [0, 2.5], [0, 4]], float)
    directions = [1, 1, 1, -1, -1, -1, -1, -1, -1, -1]
    assert route_poses(corner, directions, params, share=10.0).max_curvature > limit
    route = route_poses(corner, directions, params)
    assert route.max_curvature <= limit
    segments = split_route(route.xy, route.yaw)
    assert [segment.direction for segment in segments] == [1, -1]
    np.testing.assert_allclose(segments[0].xy[-1], [6.0, 0.0], atol=1e-9)
    assert segments[0].yaw[-1] == pytest.approx(segments[1].yaw[0], abs=1e-9)
    # A reverse pose points against the travel.
    chord = segments[1].xy[1] - segments[1].xy[0]
    heading = segments[1].yaw[0]
    assert chord @ (math.cos(heading), math.sin(heading)) < 0.0
    for segment in segments:
        path, _ = segment_path(segment)
        assert np.abs(path.knots[3]).max() <= limit * 1.05


def test_a_bend_that_cannot_be_smoothed_within_the_limit_is_refused():
    hairpin = np.array([[0, 0], [3, 0], [3, 0.5], [0, 0.5]], float)
    with pytest.raises(ValueError, match='segment 1 .*turns sharper than .* soften the bend'):
        route_poses(hairpin, [1, 1, 1, 1], VehicleParams())
    straight_on = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], float)
    with pytest.raises(ValueError, match='waypoint 2: the direction changes but'):
        route_poses(straight_on, [1, -1, -1, -1], VehicleParams())


def test_the_lhd_cycle_meets_the_issue_targets():
    result, rows = drive.lhd_cycle()
    assert result.route.directions == [1, -1, 1]
    assert result.goal_reached_at is not None, 'the dump is reached'
    for row in rows:
        assert row['samples'] > 50
        assert row['max_e_d_m'] <= 0.15, row
    for row in rows[:-1]:
        assert row['cusp_distance_m'] <= 0.3, row
    trace = result.trace
    assert np.all(np.abs(trace.gamma) <= 0.785 + 1e-9)
    assert np.all(np.isfinite(trace.u))
