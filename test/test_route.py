"""Routes without ROS: closed or open, the end of an open path, and the loop on both."""

import math

from lhd_smpc.direction import FORWARD, passed_segment_end
from lhd_smpc.metrics import summarize
from lhd_smpc.path import ReferencePath
from lhd_smpc.route import closed_of, path_from_poses
from lhd_smpc.scenario import run
from lhd_smpc.tools.benchmarks import drive
import numpy as np
import pytest


def _circle_poses(spacing=0.1):
    xy, yaw = ReferencePath.circle((11.0, -3.0), 10.0).sample(spacing)
    return xy, yaw


def _line_poses(length=20.0, step=0.5, forward=True):
    x = np.arange(0.0, length + 1e-9, step)
    xy = np.column_stack((x, np.zeros_like(x)))
    return (xy, np.zeros(len(x))) if forward else (xy[::-1], np.full(len(x), math.pi))


def test_closed_of_takes_a_loop_with_or_without_the_repeated_first_pose():
    xy, _ = _circle_poses()
    assert closed_of(xy)[0]
    closed, reason = closed_of(xy[:-1])
    assert closed and 'm from the first' in reason
    sparse, _ = _circle_poses(0.8)
    assert closed_of(sparse[:-1])[0], 'a 0.8 m gap is within the default tolerance'
    assert not closed_of(sparse[:-1], tolerance=0.5)[0]


def test_closed_of_keeps_open_what_only_ends_near_its_start():
    xy, _ = _line_poses()
    assert not closed_of(xy)[0]
    # Out and back: forward 20 m and back to the start, which the last pose repeats.
    out_back = np.vstack((xy, xy[-2::-1]))
    closed, reason = closed_of(out_back)
    assert not closed and 'turns by 180 deg' in reason
    # Three quarters of a circle and a bit: the end is near the start but not along it.
    circle, _ = _circle_poses()
    hook = np.vstack((circle[:-60], circle[-60] + [[0.0, 0.3]]))
    assert not closed_of(hook, tolerance=3.0)[0]


def test_closed_of_is_forced_by_true_or_false_and_refuses_other_choices():
    xy, _ = _line_poses()
    assert closed_of(xy, 'true') == (True, 'closed (closed: true)')
    circle, _ = _circle_poses()
    assert closed_of(circle, 'false')[0] is False
    with pytest.raises(ValueError, match='closed: expected one of auto, true, false'):
        closed_of(xy, 'maybe')
    with pytest.raises(ValueError, match='closed_tolerance'):
        closed_of(xy, 'auto', -1.0)
    assert closed_of(circle, False) == (False, 'open (closed: false)')  # a bool forces too
    assert closed_of(xy, True)[0] is True


def test_closed_of_keeps_two_distinct_poses_open_however_near():
    closed, reason = closed_of(np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0]]))
    assert not closed and 'a loop needs 3' in reason


def test_path_from_poses_closes_the_seam_of_a_loop_without_the_repeated_pose():
    xy, yaw = _circle_poses()
    with_repeat, _ = path_from_poses(xy, yaw)
    without, _ = path_from_poses(xy[:-1], yaw[:-1])
    assert without.closed and with_repeat.closed
    assert without.length == pytest.approx(with_repeat.length, abs=1e-9)
    seam = np.linspace(-0.3, 0.3, 7)
    np.testing.assert_allclose(without.position(seam), with_repeat.position(seam), atol=1e-9)


def test_passed_end_only_beyond_the_normal_through_the_last_pose_of_an_open_path():
    path = ReferencePath.line((0.0, 0.0), (20.0, 0.0))
    assert not passed_segment_end(path, FORWARD, 19.0, 19.0, 0.5)
    assert not passed_segment_end(path, FORWARD, path.length, 19.99, 1.0)
    assert passed_segment_end(path, FORWARD, path.length, 20.0, 0.3)
    assert passed_segment_end(path, FORWARD, path.length, 21.0, -0.4)
    loop = ReferencePath.circle()
    assert not passed_segment_end(loop, FORWARD, loop.length, *loop.position(loop.length))


def test_a_loop_without_the_repeated_pose_tracks_as_well_as_with_it():
    # 80 s: more than one lap of the 62.8 m circle at 2 m/s, so the seam is crossed.
    repeated = summarize(drive.closed_circle(True).trace)
    without = drive.closed_circle(False)
    forced_open = drive.closed_circle(False, 'false')
    assert without.path.closed and without.goal_reached_at is None
    metrics = summarize(without.trace)
    assert metrics['rms_e_d_m'] == pytest.approx(repeated['rms_e_d_m'], rel=1e-3)
    assert metrics['max_e_d_m'] == pytest.approx(repeated['max_e_d_m'], rel=1e-3)
    # Taken as open it ends after one lap: the vehicle stops steering and leaves the circle.
    assert forced_open.goal_reached_at is not None
    assert summarize(forced_open.trace)['rms_e_d_m'] > 10.0 * metrics['rms_e_d_m']


def test_past_the_end_of_an_open_path_the_loop_commands_zero():
    parameters = drive.paper_parameters(path_planner={
        'path.type': 'line', 'path.start': [11.0, -13.0], 'path.end': [31.0, -13.0]})
    result = run(parameters, 14.0)
    assert result.goal_reached_at is not None
    trace = result.trace
    after = trace.t >= result.goal_reached_at
    assert 9.0 < result.goal_reached_at < 11.0, 'the 20 m line at 2 m/s'
    np.testing.assert_array_equal(trace.u[after], 0.0)
    assert np.abs(trace.u[~after][-10:]).max() > 0.0
    assert trace.x[trace.t == result.goal_reached_at][0] >= 31.0 - 0.1
