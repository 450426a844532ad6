"""In-process tests of the tracking_error node over real topics."""

import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.nodes.common import LATCHED_QOS, LATEST_QOS, sensor_qos
from lhd_smpc.nodes.conversions import (fill_pose, msg_to_path, path_to_msg, seconds_to_stamp,
                                        slip_estimate_msg)
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.tracking_error import TrackingError
from lhd_smpc.path import curvature_from_poses, ReferencePath
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

CENTER = np.array([11.0, -3.0])
RADIUS = 10.0


class Driver:
    """Test-side publishers and subscribers around one tracking_error node."""

    def __init__(self, context, executor):
        self.node = Node('tracking_error_driver', context=context)
        node = self.node
        self.path_pub = node.create_publisher(Path, 'reference_path', LATCHED_QOS)
        self.odom_pub = node.create_publisher(Odometry, 'odom', sensor_qos('reliable'))
        self.joint_pub = node.create_publisher(JointState, 'joint_states',
                                               sensor_qos('reliable'))
        self.slip_pub = node.create_publisher(TwistWithCovarianceStamped, 'slip_estimate',
                                              LATEST_QOS)
        self.errors, self.references, self.diagnostics = [], [], []
        node.create_subscription(Vector3Stamped, 'tracking_error', self.errors.append,
                                 LATEST_QOS)
        node.create_subscription(Path, 'tracking_reference', self.references.append, LATEST_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)
        executor.add_node(node)

    def connected(self):
        """Return whether the node under test subscribes to every input."""
        return all(pub.get_subscription_count() > 0
                   for pub in (self.odom_pub, self.joint_pub, self.slip_pub))

    def send(self, stamp, x, y, theta, gamma, speed=2.0, frame='odom', slip=None):
        """Publish odom and joint_states (and slip_estimate) at one stamp [s]."""
        odom = Odometry()
        odom.header.stamp = seconds_to_stamp(stamp)
        odom.header.frame_id = frame
        odom.child_frame_id = 'base_link'
        fill_pose(odom.pose.pose, x, y, theta)
        odom.twist.twist.linear.x = speed
        joints = JointState()
        joints.header.stamp = odom.header.stamp
        joints.name = ['articulation_joint']
        joints.position = [gamma]
        joints.velocity = [0.0]
        if slip is not None:
            beta, alpha = slip
            self.slip_pub.publish(slip_estimate_msg(beta, alpha, None, odom.header.stamp,
                                                    'base_link'))
        self.joint_pub.publish(joints)
        self.odom_pub.publish(odom)
        return odom


def circle_path_msg(frame='odom'):
    """Return the paper circle sampled at 0.1 m as a nav_msgs/Path."""
    xy, yaw = ReferencePath.circle(CENTER, RADIUS).sample(0.1)
    return path_to_msg(xy, yaw, frame, seconds_to_stamp(0.0))


def kappa_ss(gamma, alpha, beta):
    """Steady-turn curvature with l_f = 0.6 m, l_r = 0.8 m (eq. 14, u = 0), written out."""
    return math.sin(gamma + beta - alpha) / (0.6 * math.cos(gamma - alpha) + 0.8 * math.cos(alpha))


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
    driver = Driver(context, executor)
    try:
        assert spin_until(lambda: driver.connected() and node.path is not None, 5.0)
        assert node.path.closed
        # 0.4 rad past the bottom of the circle (polar angle -pi/2 + 0.4), 0.5 m outside,
        # heading 0.1 rad left of the tangent, articulated 0.2 rad; slip beta 0.05, alpha 0.03.
        angle = -math.pi / 2 + 0.4
        x, y = CENTER + (RADIUS + 0.5) * np.array([math.cos(angle), math.sin(angle)])
        tangent = angle + math.pi / 2
        sent = driver.send(3.0, x, y, tangent + 0.1, 0.2, speed=2.0, slip=(0.05, 0.03))
        assert spin_until(lambda: driver.errors and driver.references, 5.0)
        error = driver.errors[-1]
        assert error.header.stamp == sent.header.stamp
        assert error.header.frame_id == 'odom'
        assert error.vector.x == pytest.approx(-0.5, abs=1e-6)  # outside a CCW circle: right
        assert error.vector.y == pytest.approx(0.1 + 0.05, abs=1e-6)  # course error
        assert error.vector.z == pytest.approx(kappa_ss(0.2, 0.03, 0.05) - 1.0 / RADIUS,
                                               abs=1e-6)
        reference = driver.references[-1]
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
        driver.send(3.2, x, y, tangent + 0.1, 0.2, speed=0.0, slip=(0.05, 0.03))
        assert spin_until(lambda: len(driver.errors) == 2 and len(driver.references) == 2, 5.0)
        assert driver.errors[-1].vector.y == pytest.approx(0.1, abs=1e-6)
        np.testing.assert_allclose(msg_to_path(driver.references[-1])[0], xy, atol=1e-9)
    finally:
        destroy(executor, driver.node, node, planner)


def test_nothing_without_a_path_and_nan_odometry_is_dropped(context, executor, spin_until):
    node = TrackingError(context=context)
    executor.add_node(node)
    driver = Driver(context, executor)
    try:
        assert spin_until(driver.connected, 5.0)
        assert 'reference_path' in node.diagnostics.message
        driver.send(1.0, 11.0, -13.0, 0.0, 0.0)
        assert spin_until(lambda: node.fired == 1, 5.0)
        assert node.diagnostics.message.startswith('waiting for reference_path')
        assert node.published == 0 and node.diagnostics.level == 'WARN'
        driver.path_pub.publish(circle_path_msg())
        assert spin_until(lambda: node.path is not None, 5.0)
        # The pose that waited for the path is answered once the path is there, at its stamp.
        assert spin_until(lambda: len(driver.errors) == 1, 5.0)
        assert driver.errors[0].header.stamp.sec == 1 and node.published == 1
        # NaN odometry: dropped, counted, nothing published, reported on /diagnostics.
        driver.send(2.0, math.nan, -13.0, 0.0, 0.0)
        assert spin_until(lambda: node.diagnostics.rejected['odom'] == 1, 5.0)
        assert node.published == 1

        def reported():
            for array in driver.diagnostics:
                for status in array.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.name == 'tracking_error' and values.get('rejected.odom') == '1':
                        return 'non-finite' in values['rejected.odom.last_reason']
            return False

        assert spin_until(reported, 5.0)
        # The next good message is answered, at its own stamp.
        driver.send(2.2, 11.0, -12.8, 0.0, 0.0)
        assert spin_until(lambda: len(driver.errors) == 2, 5.0)
        assert [e.header.stamp.sec + 1e-9 * e.header.stamp.nanosec for e in driver.errors] == \
            [pytest.approx(1.0), pytest.approx(2.2)]
        assert driver.errors[1].vector.x == pytest.approx(0.2, abs=1e-6)  # inside: left
        # Out of order: an older stamp is dropped and counted.
        driver.send(2.0, 11.0, -12.8, 0.0, 0.0)
        assert spin_until(lambda: node.diagnostics.rejected['odom'] == 2, 5.0)
        assert 'out of order' in node.diagnostics.reasons['odom']
        assert node.published == 2
    finally:
        destroy(executor, driver.node, node)


def test_frame_mismatch_is_an_error_and_no_output(context, executor, spin_until):
    node = TrackingError(context=context)
    executor.add_node(node)
    driver = Driver(context, executor)
    try:
        assert spin_until(driver.connected, 5.0)
        driver.path_pub.publish(circle_path_msg(frame='map'))
        assert spin_until(lambda: node.path is not None, 5.0)
        driver.send(1.0, 11.0, -13.0, 0.0, 0.0, frame='odom')
        assert spin_until(lambda: node.fired == 1, 5.0)
        assert node.diagnostics.level == 'ERROR'
        assert 'frame mismatch' in node.diagnostics.message
        assert "'map'" in node.diagnostics.message and "'odom'" in node.diagnostics.message
        assert node.diagnostics.rejected['frame'] == 1
        assert node.published == 0
    finally:
        destroy(executor, driver.node, node)


def test_malformed_inputs_are_rejected_with_reasons(context, executor, spin_until):
    node = TrackingError(context=context)
    executor.add_node(node)
    driver = Driver(context, executor)
    try:
        assert spin_until(driver.connected, 5.0)
        driver.path_pub.publish(path_to_msg(np.zeros((1, 2)), np.zeros(1), 'odom',
                                            seconds_to_stamp(0.0)))
        assert spin_until(lambda: node.diagnostics.rejected['reference_path'] == 1, 5.0)
        assert node.path is None
        joints = JointState(name=['other_joint'], position=[0.1])
        driver.joint_pub.publish(joints)
        assert spin_until(lambda: node.diagnostics.rejected['joint_states'] == 1, 5.0)
        assert 'articulation_joint' in node.diagnostics.reasons['joint_states']
        odom = Odometry()
        odom.pose.pose.orientation.w = 0.5  # not a unit quaternion
        driver.odom_pub.publish(odom)
        assert spin_until(lambda: node.diagnostics.rejected['odom'] == 1, 5.0)
        assert 'orientation' in node.diagnostics.reasons['odom']
        driver.slip_pub.publish(slip_estimate_msg(math.inf, 0.0, None, seconds_to_stamp(0.0),
                                                  'base_link'))
        assert spin_until(lambda: node.diagnostics.rejected['slip_estimate'] == 1, 5.0)
        assert node.published == 0
        refused = node.set_parameters([Parameter('prediction_horizon', value=0)])[0]
        assert not refused.successful
        assert node.get_parameter('prediction_horizon').value == 10
    finally:
        destroy(executor, driver.node, node)


def test_the_same_path_again_keeps_the_progress_and_a_new_one_replaces_it(
        context, executor, spin_until):
    node = TrackingError(context=context)
    executor.add_node(node)
    driver = Driver(context, executor)
    try:
        driver.path_pub.publish(circle_path_msg())
        assert spin_until(lambda: driver.connected() and node.paths_received == 1, 5.0)
        driver.send(1.0, 11.0, -13.0, 0.0, 0.14)
        assert spin_until(lambda: driver.errors, 5.0)
        tracker = node.tracker
        assert tracker.progress == pytest.approx(0.0, abs=1e-6)
        driver.path_pub.publish(circle_path_msg())
        assert spin_until(lambda: node.paths_received == 2, 5.0)
        assert node.tracker is tracker and tracker.progress == pytest.approx(0.0, abs=1e-6)
        # A refused path is not counted and changes nothing.
        single = circle_path_msg()
        single.poses = single.poses[:1]
        driver.path_pub.publish(single)
        assert spin_until(lambda: node.diagnostics.rejected['reference_path'] == 1, 5.0)
        assert node.paths_received == 2 and node.tracker is tracker
        xy, yaw = ReferencePath.circle(CENTER, RADIUS + 1.0).sample(0.1)
        driver.path_pub.publish(path_to_msg(xy, yaw, 'odom', seconds_to_stamp(0.0)))
        assert spin_until(lambda: node.paths_received == 3, 5.0)
        assert node.tracker is not tracker and node.tracker.progress is None
        assert node.path.length == pytest.approx(2.0 * math.pi * (RADIUS + 1.0), abs=1e-6)
    finally:
        destroy(executor, driver.node, node)
