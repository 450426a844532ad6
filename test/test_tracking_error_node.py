"""In-process tests of the tracking_error node over real topics."""

import math

from lhd_smpc.nodes.conversions import (fill_pose, msg_to_path, path_to_msg, seconds_to_stamp,
                                        stamp_to_seconds)
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.qos import LATCHED_QOS, sensor_qos
from lhd_smpc.nodes.slip_estimator import SlipEstimator
from lhd_smpc.nodes.tracking_error import TrackingError
from lhd_smpc.path import curvature_from_poses, ReferencePath
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from topic_driver import Driver

CENTER = np.array([11.0, -3.0])
RADIUS = 10.0


INPUTS = ('reference_path', 'joint_states', 'slip_estimate')
OUTPUTS = ('tracking_error', 'tracking_reference', '/diagnostics')


def _driver(context, executor, pose_topic='odometry/filtered'):
    """
    Return a driver of the node's inputs, the pose on ``pose_topic``, and its records.

    The node reads odometry/filtered by default (pose_source: filtered).

    :return: ``driver, (errors, references)``
    """
    driver = Driver(context, executor, INPUTS + (pose_topic,), OUTPUTS,
                    'tracking_error_driver', pose_topic=pose_topic)
    return driver, (driver.received['tracking_error'], driver.received['tracking_reference'])


def circle_path_msg(frame='odom'):
    """Return the paper circle sampled at 0.1 m as a nav_msgs/Path."""
    xy, yaw = ReferencePath.circle(CENTER, RADIUS).sample(0.1)
    return path_to_msg(xy, yaw, frame, seconds_to_stamp(0.0))


def kappa_ss(gamma, alpha, beta):
    """Steady-turn curvature with l_f = 0.6 m, l_r = 0.8 m (eq. 14, u = 0), written out."""
    return math.sin(gamma + beta - alpha) / (0.6 * math.cos(gamma - alpha) + 0.8 * math.cos(alpha))


@pytest.fixture
def started(context, executor):
    """Give a tracking_error node with its defaults and a driver; both destroyed after."""
    node = TrackingError(context=context)
    executor.add_node(node)
    driver, outputs = _driver(context, executor)
    try:
        yield node, driver, outputs
    finally:
        destroy(executor, driver.node, node)


def destroy(executor, *nodes):
    """Remove and destroy nodes."""
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()


def test_known_pose_on_the_circle_gives_the_known_errors(context, executor, spin_until):
    planner = PathPlanner(context=context)
    node = TrackingError(context=context, parameter_overrides=[
        Parameter('wait_for_slip', value=True), Parameter('sync_tolerance', value=0.0)])
    executor.add_node(planner)
    executor.add_node(node)
    driver, (errors, references) = _driver(context, executor)
    try:
        assert spin_until(lambda: driver.connected() and node.path is not None, 5.0)
        assert node.path.closed
        # 0.4 rad past the bottom of the circle (polar angle -pi/2 + 0.4), 0.5 m outside,
        # heading 0.1 rad left of the tangent, articulated 0.2 rad; slip beta 0.05, alpha 0.03.
        angle = -math.pi / 2 + 0.4
        x, y = CENTER + (RADIUS + 0.5) * np.array([math.cos(angle), math.sin(angle)])
        tangent = angle + math.pi / 2
        sent = driver.send_pose(3.0, x, y, tangent + 0.1, 0.2, speed=2.0, slip=(0.05, 0.03))
        assert spin_until(lambda: errors and references, 5.0)
        error = errors[-1]
        assert error.header.stamp == sent.header.stamp
        assert error.header.frame_id == 'odom'
        assert error.vector.x == pytest.approx(-0.5, abs=1e-6)  # outside a CCW circle: right
        assert error.vector.y == pytest.approx(0.1 + 0.05, abs=1e-6)  # course error
        assert error.vector.z == pytest.approx(kappa_ss(0.2, 0.03, 0.05) - 1.0 / RADIUS,
                                               abs=1e-6)
        reference = references[-1]
        assert reference.header.stamp == sent.header.stamp
        assert len(reference.poses) == 11  # N_p + 1
        xy, yaw = msg_to_path(reference)
        # k = 0 is the closest point, then s + v T_s k: 0.4 m of arc per step at 2 m/s.
        polar = angle + 0.4 * np.arange(11) / RADIUS
        np.testing.assert_allclose(xy, CENTER + RADIUS * np.stack((np.cos(polar),
                                                                   np.sin(polar)), axis=1),
                                   atol=1e-5)
        np.testing.assert_allclose(curvature_from_poses(xy, yaw), 1.0 / RADIUS, atol=1e-5)
        # The paper definition: body heading error; a stopped vehicle previews at
        # preview_speed (2 m/s by default) too.
        assert node.set_parameters([Parameter('definition', value='paper')])[0].successful
        driver.send_pose(3.2, x, y, tangent + 0.1, 0.2, speed=0.0, slip=(0.05, 0.03))
        assert spin_until(lambda: len(errors) == 2 and len(references) == 2, 5.0)
        assert errors[-1].vector.y == pytest.approx(0.1, abs=1e-6)
        np.testing.assert_allclose(msg_to_path(references[-1])[0], xy, atol=1e-9)
    finally:
        destroy(executor, driver.node, node, planner)


def test_nothing_without_a_path_and_nan_odometry_is_dropped(started, spin_until):
    node, driver, (errors, references) = started
    assert spin_until(driver.connected, 5.0)
    assert 'reference_path' in node.diagnostics.message
    driver.send_pose(1.0, 11.0, -13.0, 0.0, 0.0)
    assert spin_until(lambda: node.fired == 1, 5.0)
    assert node.diagnostics.message.startswith('waiting for reference_path')
    assert node.published == 0 and node.diagnostics.level == 'WARN'
    driver.pub['reference_path'].publish(circle_path_msg())
    assert spin_until(lambda: node.path is not None, 5.0)
    # The pose that waited for the path is answered once the path is there, at its stamp.
    assert spin_until(lambda: len(errors) == 1, 5.0)
    assert errors[0].header.stamp.sec == 1 and node.published == 1
    # NaN odometry: dropped, counted, nothing published, reported on /diagnostics.
    driver.send_pose(2.0, math.nan, -13.0, 0.0, 0.0)
    assert spin_until(lambda: node.diagnostics.rejected['odom'] == 1, 5.0)
    assert node.published == 1

    def reported():
        for array in driver.received['/diagnostics']:
            for status in array.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name == 'tracking_error' and values.get('rejected.odom') == '1':
                    return 'non-finite' in values['rejected.odom.last_reason']
        return False

    assert spin_until(reported, 5.0)
    # The next good message is answered, at its own stamp.
    driver.send_pose(2.2, 11.0, -12.8, 0.0, 0.0)
    assert spin_until(lambda: len(errors) == 2, 5.0)
    assert [e.header.stamp.sec + 1e-9 * e.header.stamp.nanosec for e in errors] == \
        [pytest.approx(1.0), pytest.approx(2.2)]
    assert errors[1].vector.x == pytest.approx(0.2, abs=1e-6)  # inside: left
    # Out of order: an older stamp is dropped and counted.
    driver.send_pose(2.0, 11.0, -12.8, 0.0, 0.0)
    assert spin_until(lambda: node.diagnostics.rejected['odom'] == 2, 5.0)
    assert 'out of order' in node.diagnostics.reasons['odom']
    assert node.published == 2


def test_frame_mismatch_is_an_error_and_no_output(started, spin_until):
    node, driver, (errors, references) = started
    assert spin_until(driver.connected, 5.0)
    driver.pub['reference_path'].publish(circle_path_msg(frame='map'))
    assert spin_until(lambda: node.path is not None, 5.0)
    driver.send_pose(1.0, 11.0, -13.0, 0.0, 0.0, frame='odom')
    assert spin_until(lambda: node.fired == 1, 5.0)
    assert node.diagnostics.level == 'ERROR'
    assert 'frame mismatch' in node.diagnostics.message
    assert "'map'" in node.diagnostics.message and "'odom'" in node.diagnostics.message
    assert node.diagnostics.rejected['frame'] == 1
    assert node.published == 0


def test_malformed_inputs_are_rejected_with_reasons(started, spin_until):
    node, driver, (errors, references) = started
    assert spin_until(driver.connected, 5.0)
    driver.pub['reference_path'].publish(path_to_msg(np.zeros((1, 2)), np.zeros(1), 'odom',
                                                     seconds_to_stamp(0.0)))
    assert spin_until(lambda: node.diagnostics.rejected['reference_path'] == 1, 5.0)
    assert node.path is None
    joints = JointState(name=['other_joint'], position=[0.1])
    driver.pub['joint_states'].publish(joints)
    assert spin_until(lambda: node.diagnostics.rejected['joint_states'] == 1, 5.0)
    assert 'articulation_joint' in node.diagnostics.reasons['joint_states']
    odom = Odometry()
    odom.pose.pose.orientation.w = 0.5  # not a unit quaternion
    driver.pub[driver.pose_topic].publish(odom)
    assert spin_until(lambda: node.diagnostics.rejected['odom'] == 1, 5.0)
    assert 'orientation' in node.diagnostics.reasons['odom']
    driver.send_slip(0.0, math.inf, 0.0)
    assert spin_until(lambda: node.diagnostics.rejected['slip_estimate'] == 1, 5.0)
    assert node.published == 0
    refused = node.set_parameters([Parameter('prediction_horizon', value=0)])[0]
    assert not refused.successful
    assert node.get_parameter('prediction_horizon').value == 10


def test_the_same_path_again_keeps_the_progress_and_a_new_one_replaces_it(
        started, spin_until):
    node, driver, (errors, references) = started
    driver.pub['reference_path'].publish(circle_path_msg())
    assert spin_until(lambda: driver.connected() and node.paths_received == 1, 5.0)
    driver.send_pose(1.0, 11.0, -13.0, 0.0, 0.14)
    assert spin_until(lambda: errors, 5.0)
    tracker = node.tracker
    assert tracker.progress == pytest.approx(0.0, abs=1e-6)
    driver.pub['reference_path'].publish(circle_path_msg())
    assert spin_until(lambda: node.paths_received == 2, 5.0)
    assert node.tracker is tracker and tracker.progress == pytest.approx(0.0, abs=1e-6)
    # A refused path is not counted and changes nothing.
    single = circle_path_msg()
    single.poses = single.poses[:1]
    driver.pub['reference_path'].publish(single)
    assert spin_until(lambda: node.diagnostics.rejected['reference_path'] == 1, 5.0)
    assert node.paths_received == 2 and node.tracker is tracker
    xy, yaw = ReferencePath.circle(CENTER, RADIUS + 1.0).sample(0.1)
    driver.pub['reference_path'].publish(path_to_msg(xy, yaw, 'odom', seconds_to_stamp(0.0)))
    assert spin_until(lambda: node.paths_received == 3, 5.0)
    assert node.tracker is not tracker and node.tracker.progress is None
    assert node.path.length == pytest.approx(2.0 * math.pi * (RADIUS + 1.0), abs=1e-6)


@pytest.mark.parametrize('pose_source, topic, other', [
    ('filtered', 'odometry/filtered', 'odom'), ('gated', 'odometry/gated', 'odometry/filtered'),
    ('raw', 'odom', 'odometry/filtered')])
def test_tracking_error_follows_the_pose_of_its_pose_source_only(
        context, executor, spin_until, pose_source, topic, other):
    overrides = [Parameter('wait_for_slip', value=True), Parameter('sync_tolerance', value=0.0)]
    if pose_source != 'filtered':
        overrides.append(Parameter('pose_source', value=pose_source))
    node = TrackingError(context=context, parameter_overrides=overrides)
    executor.add_node(node)
    driver, (errors, references) = _driver(context, executor, pose_topic=topic)
    other_pub = driver.node.create_publisher(Odometry, other, sensor_qos('reliable'))
    try:
        driver.pub['reference_path'].publish(circle_path_msg())
        assert spin_until(lambda: driver.connected() and node.path is not None
                          and other_pub.get_subscription_count() == 0, 5.0)
        assert node.pose_topic == topic
        for k, offset in enumerate((0.3, -0.2)):
            # The other topic carries a pose 1 m further out at the same stamp, first.
            stamp = 1.0 + 0.2 * k
            decoy = Odometry()
            decoy.header.stamp = seconds_to_stamp(stamp)
            decoy.header.frame_id = 'odom'
            fill_pose(decoy.pose.pose, 11.0, -13.0 - offset - 1.0, 0.0)
            other_pub.publish(decoy)
            driver.send_pose(stamp, 11.0, -13.0 + offset, 0.0, 0.0, slip=(0.0, 0.0))
            assert spin_until(lambda: len(errors) == k + 1, 5.0)
            assert errors[-1].vector.x == pytest.approx(offset, abs=1e-6)
    finally:
        destroy(executor, driver.node, node)


def test_a_loop_without_its_repeated_pose_is_closed_and_the_parameter_forces_open(
        started, spin_until):
    node, driver, (errors, references) = started
    msg = circle_path_msg()
    msg.poses = msg.poses[:-1]  # as many planners publish a loop
    driver.pub['reference_path'].publish(msg)
    assert spin_until(lambda: driver.connected() and node.path is not None, 5.0)
    values = node.diagnostics.values
    assert node.path.closed and values['path_closed'] is True
    assert 'closed (closed: auto' in values['path_closed_reason']
    assert node.path.length == pytest.approx(2.0 * math.pi * RADIUS, abs=1e-6)
    assert node.set_parameters([Parameter('closed', value='false')])[0].successful
    assert not node.path.closed and values['path_closed'] is False
    assert values['path_closed_reason'] == 'open (closed: false)'
    assert not node.set_parameters([Parameter('closed', value='maybe')])[0].successful
    assert not node.set_parameters([Parameter('closed_tolerance', value=-1.0)])[0].successful


def _straight_chain(context, executor, pose_source):
    """slip_estimator and tracking_error in lockstep on the x axis; return both."""
    estimator = SlipEstimator(context=context, parameter_overrides=[
        Parameter('sync_tolerance', value=0.0)])
    node = TrackingError(context=context, parameter_overrides=[
        Parameter('wait_for_slip', value=True), Parameter('sync_tolerance', value=0.0),
        Parameter('pose_source', value=pose_source)])
    for each in (estimator, node):
        executor.add_node(each)
    return estimator, node


@pytest.mark.parametrize('pose_source', ['filtered', 'gated', 'raw'])
def test_a_localisation_glitch_hardly_moves_e_d_with_the_filtered_pose(
        context, executor, spin_until, pose_source):
    """A 0.5 m jump of the published pose for 1 s at 50 Hz: < 0.04 m in e_d, not raw."""
    estimator, node = _straight_chain(context, executor, pose_source)
    driver, (errors, references) = _driver(context, executor, pose_topic='odom')
    xy = np.column_stack((np.linspace(-10.0, 100.0, 1101), np.zeros(1101)))
    rng = np.random.default_rng(4)
    period, speed = 0.02, 2.0
    try:
        driver.pub['reference_path'].publish(path_to_msg(xy, np.zeros(len(xy)), 'odom',
                                                         seconds_to_stamp(0.0)))
        readers = 2 if pose_source == 'raw' else 1
        assert spin_until(lambda: driver.pub[driver.pose_topic].get_subscription_count() == readers
                          and (pose_source == 'raw'
                               or estimator.count_subscribers(node.pose_topic) == 1)
                          and estimator.count_subscribers('slip_estimate') == 1
                          and node.path is not None, 5.0)
        e_d_at = {}
        for k in range(301):   # 6 s: 3 s settling, the glitch 3-4 s, 2 s after
            t = 1.0 + period * k
            y = rng.normal(0.0, 0.02)
            if 4.0 - 1e-9 <= t < 5.0 - 1e-9:
                y += 0.5
            driver.send_pose(t, speed * period * k + rng.normal(0.0, 0.02), y,
                             rng.normal(0.0, 0.005), rng.normal(0.0, 0.002), speed=speed)
            assert spin_until(lambda: len(errors) == k + 1, 5.0), (
                f'no tracking_error for stamp {t:.2f} s')
            e_d_at[t] = errors[-1].vector.x
        assert estimator.published == 301 and estimator.ekf.rejected['gate'] == 50
        settled = [abs(e_d) for t, e_d in e_d_at.items() if 3.0 <= t < 4.0 - 1e-9]
        moved = max(abs(e_d) for t, e_d in e_d_at.items() if t >= 4.0 - 1e-9) - max(settled)
        if pose_source != 'raw':
            assert moved < 0.04, f'the glitch moved e_d by {moved:.3f} m'
        else:
            assert moved > 0.4, f'the raw pose moved e_d by {moved:.3f} m only'
    finally:
        destroy(executor, driver.node, node, estimator)


def test_past_the_end_of_an_open_path_goal_reached_is_latched_and_in_diagnostics(
        started, spin_until):
    node, driver, (errors, references) = started
    line = ReferencePath.line((0.0, 0.0), (20.0, 0.0))
    driver.pub['reference_path'].publish(path_to_msg(*line.sample(0.1), 'odom',
                                                     seconds_to_stamp(0.0)))
    assert spin_until(lambda: driver.connected() and node.path is not None, 5.0)
    assert not node.path.closed and node.goal_reached is False
    driver.send_pose(1.0, 18.0, 0.2, 0.0, 0.0)
    assert spin_until(lambda: len(errors) == 1, 5.0)
    assert node.goal_reached is False
    assert node.diagnostics.message == 'tracking'
    driver.send_pose(2.0, 20.05, 0.2, 0.0, 0.0)
    assert spin_until(lambda: len(errors) == 2, 5.0)
    assert node.goal_reached is True
    assert node.diagnostics.values['goal_reached'] is True
    assert node.diagnostics.message == 'goal reached: past the end of the path'
    # A mission layer that subscribes late still gets it (transient local).
    late = []
    driver.node.create_subscription(Bool, 'goal_reached', late.append, LATCHED_QOS)
    assert spin_until(lambda: late, 5.0)
    assert late[-1].data is True
    # A new path starts over.
    longer = ReferencePath.line((0.0, 0.0), (40.0, 0.0))
    driver.pub['reference_path'].publish(path_to_msg(*longer.sample(0.1), 'odom',
                                                     seconds_to_stamp(0.0)))
    assert spin_until(lambda: late[-1].data is False, 5.0)
    assert node.goal_reached is False


def test_reverse_segment_previews_in_travel_order_and_stops_at_the_cusp(started, spin_until):
    node, driver, (errors, references) = started
    # Forward 10 m along +x, then reverse back to x = 4 m: the heading stays 0 (Nav2 poses).
    x = np.concatenate((np.arange(0.0, 10.01, 0.5), np.arange(9.5, 3.99, -0.5)))
    xy = np.column_stack((x, np.zeros_like(x)))
    driver.pub['reference_path'].publish(path_to_msg(xy, np.zeros(len(x)), 'odom',
                                                     seconds_to_stamp(0.0)))
    assert spin_until(lambda: driver.connected() and node.route is not None, 5.0)
    values = node.diagnostics.values
    assert values['cusps'] == 1 and values['segments'] == 'forward 10.00 m, reverse 6.00 m'
    assert values['path_closed'] is False
    driver.send_pose(1.0, 9.0, 0.0, 0.0, 0.0, speed=2.0)
    assert spin_until(lambda: len(references) == 1, 5.0)
    preview, _ = msg_to_path(references[-1])
    assert preview[:, 0].max() == pytest.approx(10.0), 'the preview stops at the cusp'
    # Stopped 0.2 m before the cusp: the reverse segment is next.
    driver.send_pose(2.0, 9.8, 0.1, 0.0, 0.0, speed=0.0)
    assert spin_until(lambda: len(errors) == 2, 5.0)
    assert values['segment'] == 2 and values['direction'] == 'reverse'
    assert errors[-1].vector.x == pytest.approx(0.1, abs=1e-9)  # left of the heading
    driver.send_pose(3.0, 6.0, 0.0, 0.0, 0.0, speed=-1.5)
    assert spin_until(lambda: len(references) == 3, 5.0)
    preview, yaw = msg_to_path(references[-1])
    np.testing.assert_allclose(preview[:, 0], np.maximum(6.0 - 0.3 * np.arange(11), 4.0),
                               atol=1e-6)
    np.testing.assert_allclose(yaw, 0.0, atol=1e-9)  # the vehicle heading, not the travel
    assert node.goal_reached is False
    driver.send_pose(4.0, 3.9, 0.0, 0.0, 0.0, speed=-1.5)
    assert spin_until(lambda: node.goal_reached, 5.0)


def test_in_real_time_a_second_slip_estimator_in_the_domain_gets_no_second_answer(
        context, executor, spin_until):
    # The deployed chain (sync_tolerance 0.05) beside another slip_estimator of the same
    # odometry (another chain's, in the same DDS domain): odometry/filtered comes twice per
    # stamp, sometimes with the same values. Each stamp is answered once, nothing re-sent.
    node = TrackingError(context=context)
    estimators = [SlipEstimator(context=context),
                  SlipEstimator(context=context, cli_args=[
                      '--ros-args', '-r', '__node:=other_slip_estimator', '-p',
                      'sync_tolerance:=0.0'])]
    for each in [node] + estimators:
        executor.add_node(each)
    driver = Driver(context, executor, ('reference_path', 'odom', 'joint_states'),
                    ('tracking_error', 'odometry/filtered'), 'tracking_error_driver')
    errors, poses = driver.received['tracking_error'], driver.received['odometry/filtered']
    try:
        driver.pub['reference_path'].publish(circle_path_msg())
        assert spin_until(lambda: driver.connected() and node.path is not None, 5.0)
        stamps = [1.0 + 0.02 * k for k in range(10)]
        for count, stamp in enumerate(stamps, start=1):
            driver.send_pose(stamp, 11.0 + 2.0 * (stamp - 1.0), -13.0, 0.0, 0.0)
            assert spin_until(lambda: len(poses) >= 2 * count and len(errors) >= count), stamp
        assert spin_until(lambda: node.diagnostics.rejected['repeated_stamp'] == len(stamps))
        assert [stamp_to_seconds(error.header.stamp) for error in errors] == \
            pytest.approx(stamps, abs=1e-9)
        assert node.resent == 0 and node.published == len(stamps)
        assert 'second publisher' in node.diagnostics.reasons['repeated_stamp']
    finally:
        destroy(executor, driver.node, node, *estimators)


def test_both_outputs_of_a_stamp_are_built_before_either_is_published(
        context, executor, spin_until, monkeypatch):
    # switching_mpc steps on the pair of a stamp; a publication wakes its readers, which on a
    # busy machine take the CPU before the next one is out: nothing is built between the two.
    import lhd_smpc.nodes.tracking_error as module
    planner = PathPlanner(context=context)
    node = TrackingError(context=context)
    executor.add_node(planner)
    executor.add_node(node)
    driver, (errors, references) = _driver(context, executor)
    events = []
    build = module.path_to_msg
    monkeypatch.setattr(module, 'path_to_msg',
                        lambda *args, **kwargs: events.append('build') or build(*args, **kwargs))
    for name, publisher in (('tracking_error', node._error_pub),
                            ('tracking_reference', node._reference_pub)):
        monkeypatch.setattr(publisher, 'publish', lambda msg, name=name, publish=publisher.publish:
                            events.append(name) or publish(msg))
    try:
        assert spin_until(lambda: driver.connected() and node.path is not None, 5.0)
        driver.send_pose(1.0, 11.0, -13.0, 0.0, 0.0, slip=(0.0, 0.0))
        assert spin_until(lambda: errors and references, 5.0)
        assert events == ['build', 'tracking_error', 'tracking_reference']
    finally:
        destroy(executor, driver.node, node, planner)
