"""Reference paths: builders, evaluation, projection, preview (no ROS)."""

import math

from lhd_smpc.geometry import wrap_angle
from lhd_smpc.path import (build_path, curvature_from_poses, distinct_indices,
                           load_waypoints_csv, MAX_KNOTS, parametric_curvature,
                           ProjectionSettings, ReferencePath, resampling_error)
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

CENTER = np.array([11.0, -3.0])
RADIUS = 10.0


def polar(angle, radius=RADIUS, center=CENTER):
    """Return the point at ``angle`` on the circle of ``radius`` about ``center``."""
    return center + radius * np.array([math.cos(angle), math.sin(angle)])


@pytest.mark.parametrize('direction, sign', [('ccw', 1.0), ('cw', -1.0)])
def test_circle_matches_the_analytic_circle(direction, sign):
    path = ReferencePath.circle(CENTER, RADIUS, direction=direction, start_angle=0.3)
    assert path.closed
    assert path.length == pytest.approx(2 * math.pi * RADIUS, abs=1e-9)
    s = np.linspace(0.0, path.length, 777)
    angle = 0.3 + sign * s / RADIUS
    expected = CENTER + RADIUS * np.stack((np.cos(angle), np.sin(angle)), axis=1)
    np.testing.assert_allclose(path.position(s), expected, atol=1e-8)
    np.testing.assert_allclose(wrap_angle(path.heading(s) - (angle + sign * math.pi / 2)), 0.0,
                               atol=1e-9)
    np.testing.assert_allclose(path.curvature(s), sign / RADIUS, atol=1e-9)
    # s wraps on a closed path.
    np.testing.assert_allclose(path.position(s[100] + 3 * path.length), expected[100], atol=1e-8)


@pytest.mark.parametrize('direction', ['ccw', 'cw'])
@pytest.mark.parametrize('offset', [-2.5, -0.3, 0.0, 0.4, 2.9])
def test_circle_projection_is_exact_with_left_positive(direction, offset):
    """Inside a CCW circle is left (+), inside a CW circle is right (-)."""
    sign = 1.0 if direction == 'ccw' else -1.0
    path = ReferencePath.circle(CENTER, RADIUS, direction=direction, start_angle=-math.pi / 2)
    for angle in (-1.234, 0.05, 2.0, 3.1):
        # Not on a knot: the answer must be interpolated, not the nearest sample.
        pose = polar(angle, RADIUS - sign * offset)
        result = path.project(pose)
        s_expected = (sign * (angle + math.pi / 2)) % (2 * math.pi) * RADIUS
        assert result.s == pytest.approx(s_expected, abs=1e-8)
        assert result.lateral == pytest.approx(offset, abs=1e-8)
        assert result.distance == pytest.approx(abs(offset), abs=1e-8)
        assert result.heading == pytest.approx(wrap_angle(angle + sign * math.pi / 2), abs=1e-9)
        assert result.curvature == pytest.approx(sign / RADIUS, abs=1e-9)
        np.testing.assert_allclose(result.point, polar(angle), atol=1e-8)
        assert not result.lost


def test_line_projection_signs_and_clamping():
    path = ReferencePath.line((1.0, 1.0), (1.0 + 6.0, 1.0 + 8.0))  # heading atan2(8, 6)
    heading = math.atan2(8.0, 6.0)
    tangent = np.array([0.6, 0.8])
    normal = np.array([-0.8, 0.6])  # left
    assert path.length == pytest.approx(10.0)
    assert not path.closed
    for along, side in ((3.3333, 1.5), (7.77, -0.25), (0.013, 0.0)):
        result = path.project(np.array([1.0, 1.0]) + along * tangent + side * normal)
        assert result.s == pytest.approx(along, abs=1e-9)
        assert result.lateral == pytest.approx(side, abs=1e-9)
        assert result.heading == pytest.approx(heading, abs=1e-12)
        assert result.curvature == pytest.approx(0.0, abs=1e-12)
    before = path.project(np.array([1.0, 1.0]) - 2.0 * tangent + 0.5 * normal)
    assert before.s == 0.0
    assert before.distance == pytest.approx(math.hypot(2.0, 0.5))
    after = path.project(np.array([1.0, 1.0]) + 12.0 * tangent)
    assert after.s == pytest.approx(10.0)
    np.testing.assert_allclose(path.position(15.0), [7.0, 9.0])  # clamped, not extrapolated


def drive_along(path, s_values, lateral):
    """Return poses offset ``lateral`` to the left of the path at ``s_values``."""
    points = path.position(s_values)
    heading = np.array([path.heading(s) for s in s_values])
    return points + lateral * np.stack((-np.sin(heading), np.cos(heading)), axis=1)


def test_figure_eight_progress_never_jumps_through_the_crossing():
    path = ReferencePath.figure_eight((0.0, 0.0), half_length=10.0, half_width=5.0)
    # The crossing is at s = 0 and at s = length / 2; drive through the second one, 0.4 m per
    # step (v T_s), 0.3 m to the left of the path.
    half = path.length / 2
    s_true = np.arange(half - 6.0, half + 6.0, 0.4)
    poses = drive_along(path, s_true, 0.3)
    # Near the crossing some poses are closer to the other branch: the test means something.
    jumped = [abs(path.project(p).s - s) > 1.0 for p, s in zip(poses, s_true)]
    assert any(jumped)
    progress = path.project(poses[0]).s
    assert progress == pytest.approx(s_true[0], abs=1e-6)
    for pose, s in zip(poses[1:], s_true[1:]):
        result = path.project(pose, s_hint=progress)
        assert result.s - progress == pytest.approx(0.4, abs=1e-6)
        assert result.s == pytest.approx(s, abs=1e-6)
        assert result.lateral == pytest.approx(0.3, abs=1e-6)
        assert not result.full_search
        progress = result.s


def test_figure_eight_crossing_at_the_start_wraps_without_jumping():
    path = ReferencePath.figure_eight((2.0, -1.0), half_length=8.0, half_width=4.0)
    s_true = np.arange(path.length - 3.0, path.length + 3.0, 0.4)
    poses = drive_along(path, s_true, -0.2)
    progress = path.project(poses[0]).s
    for pose, s in zip(poses[1:], s_true[1:]):
        result = path.project(pose, s_hint=progress)
        assert wrap_angle((result.s - s) / path.length * 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-7)
        assert 0.0 <= result.s < path.length
        progress = result.s


@pytest.mark.parametrize('branch', [0, 1])
def test_a_full_search_on_the_crossing_takes_the_branch_along_the_heading(branch):
    path = ReferencePath.figure_eight((2.0, -1.0), half_length=10.0, half_width=5.0)
    s_branch = branch * path.length / 2      # both branches pass the crossing (the center)
    heading = path.heading(np.array([s_branch]))[0]
    rng = np.random.default_rng(7)
    fixes = (2.0, -1.0) + rng.normal(0.0, 0.03, (200, 2))
    # By distance alone about half the noisy fixes land on the other branch.
    other = [abs(wrap_angle((path.project(p).s - s_branch) / path.length * 2 * math.pi)) > 0.5
             for p in fixes]
    assert 0.25 < np.mean(other) < 0.75
    for fix in fixes:
        result = path.project(fix, heading=heading + rng.normal(0.0, 0.2))
        assert result.full_search
        assert abs(wrap_angle((result.s - s_branch) / path.length * 2 * math.pi)) < 0.05
        assert abs(wrap_angle(result.heading - heading)) < 0.05


def test_a_nearer_branch_beats_a_better_aligned_one_beyond_the_margin():
    # A vehicle on the first leg of the hairpin, turned to the other leg's heading (1.6 m off).
    legs = [(x, 0.0) for x in np.arange(0.0, 20.1, 2.0)] + \
        [(x, 1.6) for x in np.arange(20.0, -0.1, -2.0)]
    path = ReferencePath.from_waypoints(legs)
    result = path.project((8.0, 0.1), heading=math.pi)
    assert result.point[1] == pytest.approx(0.0, abs=1e-6)
    wide = ProjectionSettings(branch_margin=2.0)
    assert path.project((8.0, 0.1), settings=wide, heading=math.pi).point[1] == \
        pytest.approx(1.6, abs=1e-6)


def test_progress_on_a_loop_shorter_than_the_window_stays_on_its_branch():
    path = ReferencePath.figure_eight((0.0, 0.0), half_length=1.2, half_width=0.6)
    assert path.length < ProjectionSettings().window_behind + ProjectionSettings().window_ahead
    s_true = np.arange(0.1, 3.0 * path.length, 0.05)
    poses = drive_along(path, s_true % path.length, 0.02)
    progress = s_true[0]
    for pose, s in zip(poses[1:], s_true[1:]):
        result = path.project(pose, s_hint=progress)
        assert wrap_angle((result.s - s) / path.length * 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-6)
        assert not result.full_search
        progress = result.s


def test_hairpin_progress_stays_on_its_branch():
    # Two parallel 20 m legs 1.6 m apart joined by a tight turn.
    legs = [(x, 0.0) for x in np.arange(0.0, 20.1, 2.0)] + \
        [(x, 1.6) for x in np.arange(20.0, -0.1, -2.0)]
    path = ReferencePath.from_waypoints(legs)
    # Along the first leg, 0.9 m to its left: 0.7 m from the other leg.
    s_true = np.arange(path.project((2.0, 0.0)).s, path.project((16.0, 0.0)).s, 0.4)
    poses = drive_along(path, s_true, 0.9)
    assert all(abs(path.project(p).s - s) > 5.0 for p, s in zip(poses, s_true))
    progress = s_true[0]
    for pose, s in zip(poses, s_true):
        result = path.project(pose, s_hint=progress)
        assert result.s == pytest.approx(s, abs=1e-6)
        assert result.lateral == pytest.approx(0.9, abs=1e-6)
        progress = result.s


def test_lost_vehicle_triggers_a_full_search_and_the_flag():
    path = ReferencePath.circle(CENTER, RADIUS)
    settings = ProjectionSettings(window_behind=1.0, window_ahead=2.0, lost_distance=1.5)
    # Teleported a quarter lap ahead, on the path: the window misses it, the full search finds it.
    pose = polar(0.0)
    result = path.project(pose, s_hint=0.0, settings=settings)
    assert result.full_search
    assert not result.lost
    assert result.s == pytest.approx(RADIUS * math.pi / 2, abs=1e-8)
    # Far from the path everywhere: lost.
    far = path.project(CENTER + np.array([0.5, 0.2]), s_hint=result.s, settings=settings)
    assert far.lost and far.full_search
    assert far.distance > 1.5


def test_projection_rejects_non_finite_input():
    path = ReferencePath.line()
    with pytest.raises(ValueError, match='xy'):
        path.project((math.nan, 0.0))
    with pytest.raises(ValueError, match='s_hint'):
        path.project((1.0, 0.0), s_hint=math.inf)
    with pytest.raises(ValueError, match='heading'):
        path.project((1.0, 0.0), heading=math.nan)


def spline_reference(points, closed):
    """Independent spline curvature, computed here straight from scipy."""
    if closed:
        points = np.vstack((points, points[:1]))
    u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))))
    return CubicSpline(u, points, bc_type='periodic' if closed else 'natural'), u


@pytest.mark.parametrize('closed', [False, True])
def test_spline_passes_its_waypoints_with_continuous_curvature(closed):
    points = np.array([[0.0, 0.0], [6.0, 1.0], [10.0, 6.0], [8.0, 12.0], [1.0, 10.0],
                       [-3.0, 5.0]])
    path = ReferencePath.from_waypoints(points, closed=closed)
    assert path.closed == closed
    for point in points:
        assert path.project(point).distance < 1e-9
    spline, u = spline_reference(points, closed)
    # Curvature equals the spline's, away from and at the waypoints.
    for parameter in np.concatenate((np.linspace(u[0], u[-1], 37)[1:-1], u[1:-1])):
        first, second = spline(parameter, 1), spline(parameter, 2)
        kappa = (first[0] * second[1] - first[1] * second[0]) / np.hypot(*first) ** 3
        result = path.project(spline(parameter))
        assert result.distance < 1e-6
        assert result.curvature == pytest.approx(kappa, abs=2e-4)
    # Continuous: no jump at any knot, and bounded change on a fine grid.
    s_knots = path.knots[0]
    epsilon = 1e-7
    left = path.curvature(s_knots[1:-1] - epsilon)
    right = path.curvature(s_knots[1:-1] + epsilon)
    assert np.max(np.abs(left - right)) < 1e-5
    fine = np.linspace(0.0, path.length, 20001)
    assert np.max(np.abs(np.diff(path.curvature(fine)))) < 5.0 * (fine[1] - fine[0])


def test_from_waypoints_removes_duplicates_and_rejects_bad_input():
    path = ReferencePath.from_waypoints([[0.0, 0.0], [0.0, 0.0], [5.0, 0.0], [5.0, 0.0],
                                         [10.0, 2.0]])
    assert path.project((5.0, 0.0)).distance < 1e-9
    closing = ReferencePath.from_waypoints([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 0.0]],
                                           closed=True)
    assert closing.closed
    with pytest.raises(ValueError, match='at least 2 distinct'):
        ReferencePath.from_waypoints([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match='at least 3 distinct'):
        ReferencePath.from_waypoints([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], closed=True)
    with pytest.raises(ValueError, match='non-finite coordinate at index 1'):
        ReferencePath.from_waypoints([[0.0, 0.0], [math.nan, 1.0], [2.0, 2.0]])
    with pytest.raises(ValueError, match='shape'):
        ReferencePath.from_waypoints([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match='radius'):
        ReferencePath.circle(radius=0.0)
    with pytest.raises(ValueError, match='radius'):
        ReferencePath.circle(radius=-1.0)
    with pytest.raises(ValueError, match='direction'):
        ReferencePath.circle(direction='left')
    with pytest.raises(ValueError, match='end'):
        ReferencePath.line((1.0, 2.0), (1.0, 2.0))


def test_constructor_rejects_inconsistent_knots():
    with pytest.raises(ValueError, match='strictly increasing'):
        ReferencePath([0.0, 1.0, 1.0], [[0, 0], [1, 0], [1, 0]], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match='at least two knots'):
        ReferencePath([0.0], [[0, 0]], [0], [0])
    with pytest.raises(ValueError, match='end where it starts'):
        ReferencePath([0.0, 1.0], [[0, 0], [1, 0]], [0, 0], [0, 0], closed=True)
    with pytest.raises(ValueError, match='curvature: non-finite'):
        ReferencePath([0.0, 1.0], [[0, 0], [1, 0]], [0, 0], [0, math.nan])


def test_csv_waypoints(tmp_path):
    good = tmp_path / 'path.csv'
    good.write_text('# a comment\nx,y\n0.0,0.0\n\n5.0, 1.0\n10.0,0.0,ignored\n')
    np.testing.assert_allclose(load_waypoints_csv(good), [[0, 0], [5, 1], [10, 0]])
    path = build_path({'type': 'csv', 'csv_file': str(good)})
    assert path.project((5.0, 1.0)).distance < 1e-9
    bad = tmp_path / 'bad.csv'
    bad.write_text('0.0,0.0\n1.0,abc\n')
    with pytest.raises(ValueError, match='line 2'):
        load_waypoints_csv(bad)
    with pytest.raises(ValueError, match='cannot read'):
        load_waypoints_csv(tmp_path / 'missing.csv')


def test_build_path_from_plain_dicts():
    circle = build_path({'type': 'circle', 'center': [11.0, -3.0], 'radius': 10.0})
    np.testing.assert_allclose(circle.position(0.0), [11.0, -13.0], atol=1e-12)
    assert circle.heading(0.0) == pytest.approx(0.0, abs=1e-12)
    line = build_path({'type': 'line', 'start': [0.0, 0.0], 'end': [3.0, 4.0], 'spacing': 0.5})
    assert line.length == pytest.approx(5.0)
    eight = build_path({'type': 'figure_eight', 'half_length': 6.0, 'half_width': 3.0})
    assert eight.closed
    s_curve = build_path({'type': 's_curve', 'length': 10.0, 'offset': 2.0, 'lead': 1.0,
                          'heading': math.pi / 2, 'start': [1.0, 1.0]})
    np.testing.assert_allclose(s_curve.position(s_curve.length), [1.0 - 2.0, 1.0 + 12.0],
                               atol=1e-9)
    flat = build_path({'type': 'waypoints', 'waypoints': [0.0, 0.0, 4.0, 0.0, 8.0, 3.0]})
    assert flat.project((8.0, 3.0)).distance < 1e-9
    with pytest.raises(ValueError, match='type'):
        build_path({'type': 'spiral'})
    with pytest.raises(ValueError, match='radius: not a line path setting'):
        build_path({'type': 'line', 'radius': 3.0})
    with pytest.raises(ValueError, match='even count'):
        build_path({'type': 'waypoints', 'waypoints': [0.0, 0.0, 4.0]})
    with pytest.raises(ValueError, match='closed'):
        build_path({'type': 'waypoints', 'waypoints': [0.0, 0.0, 4.0, 0.0], 'closed': 1})
    with pytest.raises(ValueError, match='csv_file'):
        build_path({'type': 'csv', 'csv_file': ''})


def test_s_curve_shape_and_curvature():
    path = ReferencePath.s_curve((0.0, 0.0), 0.0, length=20.0, offset=5.0, lead=5.0)
    np.testing.assert_allclose(path.position(0.0), [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(path.position(path.length), [30.0, 5.0], atol=1e-9)
    assert path.heading(path.length) == pytest.approx(0.0, abs=1e-12)
    kappa = path.curvature(np.linspace(0.0, path.length, 5001))
    assert np.max(kappa) > 0.0 > np.min(kappa)  # left then right: an S
    assert np.max(np.abs(np.diff(kappa))) < 1e-3
    assert path.curvature(5.0) == pytest.approx(0.0, abs=1e-9)


def test_preview_wraps_on_closed_paths_and_clamps_on_open_ones():
    circle = ReferencePath.circle(CENTER, RADIUS)
    s_k, xy, heading, kappa = circle.preview(circle.length - 1.0, 0.4, 10)
    assert s_k.shape == (11,) and xy.shape == (11, 2)
    np.testing.assert_allclose(s_k, np.mod(circle.length - 1.0 + 0.4 * np.arange(11),
                                           circle.length), atol=1e-9)
    angle = -math.pi / 2 + s_k / RADIUS
    np.testing.assert_allclose(xy, CENTER + RADIUS * np.stack((np.cos(angle), np.sin(angle)),
                                                              axis=1), atol=1e-8)
    np.testing.assert_allclose(wrap_angle(heading - angle - math.pi / 2), 0.0, atol=1e-9)
    np.testing.assert_allclose(kappa, 1.0 / RADIUS, atol=1e-9)
    line = ReferencePath.line((0.0, 0.0), (10.0, 0.0))
    s_k, xy, _, _ = line.preview(8.5, 0.4, 10)
    np.testing.assert_allclose(s_k, np.minimum(8.5 + 0.4 * np.arange(11), 10.0))
    np.testing.assert_allclose(xy[-1], [10.0, 0.0])
    with pytest.raises(ValueError, match='count'):
        line.preview(0.0, 0.4, -1)


def test_sample_and_from_poses_round_trip():
    for path in (ReferencePath.circle(CENTER, RADIUS, direction='cw'),
                 ReferencePath.figure_eight(half_length=10.0, half_width=5.0),
                 ReferencePath.s_curve()):
        xy, yaw = path.sample(0.1)
        assert len(xy) == math.ceil(path.length / 0.1 - 1e-9) + 1
        rebuilt = ReferencePath.from_poses(xy, yaw)
        assert rebuilt.closed == path.closed
        assert rebuilt.length == pytest.approx(path.length, rel=1e-5)
        s = np.linspace(0.0, path.length, 501)
        np.testing.assert_allclose(rebuilt.position(s * rebuilt.length / path.length),
                                   path.position(s), atol=1e-4)
        np.testing.assert_allclose(rebuilt.curvature(s * rebuilt.length / path.length),
                                   path.curvature(s), atol=2e-3)
    with pytest.raises(ValueError, match='two distinct'):
        ReferencePath.from_poses([[1.0, 1.0], [1.0, 1.0]], [0.0, 0.0])
    with pytest.raises(ValueError, match='do not follow'):
        ReferencePath.from_poses([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [0.0, math.pi, 0.0])


def test_curvature_from_poses_recovers_the_preview_curvature():
    circle = ReferencePath.circle(CENTER, RADIUS, direction='cw')
    _, xy, heading, _ = circle.preview(3.0, 0.4, 10)
    kappa = curvature_from_poses(xy, heading)
    assert kappa.shape == (10,)
    np.testing.assert_allclose(kappa, -1.0 / RADIUS, atol=1e-9)
    # At the clamped end of an open path the poses coincide: the value carries over.
    arc = ReferencePath.from_waypoints([[0.0, 0.0], [5.0, 1.0], [10.0, 4.0]])
    _, xy, heading, _ = arc.preview(arc.length - 1.0, 0.4, 10)
    kappa = curvature_from_poses(xy, heading)
    assert np.all(np.isfinite(kappa))
    assert kappa[2] != 0.0
    np.testing.assert_array_equal(kappa[3:], kappa[2])
    with pytest.raises(ValueError, match='two poses'):
        curvature_from_poses([[0.0, 0.0]], [0.0])


def test_short_previews_and_pose_curvatures_agree_with_the_array_evaluation():
    # Short previews are evaluated on Python floats: the values equal numpy's exactly.
    for path in (ReferencePath.circle(CENTER, RADIUS), ReferencePath.s_curve(),
                 ReferencePath.figure_eight(half_length=10.0, half_width=5.0)):
        for s, step in ((0.0, 0.4), (path.length - 1.0, 0.4), (3.3, -0.7), (1.0, 0.0)):
            s_k, xy, heading, kappa = path.preview(s, step, 10)
            np.testing.assert_array_equal(s_k, path.wrap(s + step * np.arange(11)))
            np.testing.assert_array_equal(xy, path.position(s_k))
            np.testing.assert_array_equal(heading, path.heading(s_k))
            np.testing.assert_array_equal(kappa, path.curvature(s_k))
            long_s, long_xy, long_heading, long_kappa = path.preview(s, step, 100)
            np.testing.assert_array_equal(long_xy[:11], xy)
            np.testing.assert_array_equal(long_heading[:11], heading)
            # The pose curvature of a short preview equals that of the first poses of a long
            # one (evaluated by numpy).
            np.testing.assert_array_equal(curvature_from_poses(xy, heading),
                                          curvature_from_poses(long_xy, long_heading)[:10])


def test_resampling_error_is_what_a_consumer_rebuilding_from_poses_loses():
    line = ReferencePath.line((0.0, 0.0), (30.0, 10.0))
    assert resampling_error(line, 25.0)[2] < 1e-12            # two poses give a line back
    circle = ReferencePath.circle(CENTER, RADIUS)
    xy, yaw, error = resampling_error(circle, 0.1)
    assert error < 1e-9 and len(xy) == len(yaw) == math.ceil(2 * math.pi * RADIUS / 0.1) + 1
    assert resampling_error(circle, 25.0)[2] == math.inf      # four poses: no path
    curve = ReferencePath.s_curve()
    errors = [resampling_error(curve, spacing)[2] for spacing in (0.5, 2.0, 12.0, 100.0)]
    assert errors == sorted(errors) and errors[0] < 1e-5 and errors[2] > 0.05
    assert errors[3] > 0.5        # only the ends left: the shift between them is lost


def test_a_path_with_too_many_knots_is_refused_before_it_is_built():
    with pytest.raises(ValueError, match='knots'):
        ReferencePath.circle(radius=1e12)
    with pytest.raises(ValueError, match='knots'):
        ReferencePath.line((0.0, 0.0), (1e9, 0.0))
    s = np.arange(MAX_KNOTS + 1, dtype=float)
    with pytest.raises(ValueError, match='knots'):
        ReferencePath(s, np.column_stack((s, 0.0 * s)), 0.0 * s, 0.0 * s)


def test_parametric_curvature_of_a_circle_is_its_inverse_radius_with_the_turn_sign():
    u = np.linspace(0.0, 6.0, 7)
    dp = np.column_stack((-4.0 * np.sin(u), 4.0 * np.cos(u)))   # counter-clockwise, r = 4
    ddp = np.column_stack((-4.0 * np.cos(u), -4.0 * np.sin(u)))
    np.testing.assert_allclose(parametric_curvature(dp, ddp), 0.25)
    np.testing.assert_allclose(parametric_curvature(-dp, ddp), -0.25)  # clockwise


def test_distinct_indices_drop_consecutive_repeats_only():
    points = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1e-9], [0.0, 0.0]])
    assert distinct_indices(points) == [0, 2, 4]
