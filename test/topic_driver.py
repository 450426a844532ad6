"""
The test side of the topic graph: every topic with its type and QoS, and a driver node.

A :class:`Driver` stands beside the nodes under test in the test's context: it publishes their
inputs (``pub[topic]``, with ``send_*`` for whole messages) and records their outputs
(``received[topic]``, in arrival order). The test modules import it as ``topic_driver``: pytest
puts ``test/`` on ``sys.path`` (the rootdir's conftest.py is there, and the test modules are
not a package), in one process and in every xdist worker alike.
"""

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.nodes.conversions import (articulation_command, fill_pose, path_to_msg,
                                        seconds_to_stamp, slip_estimate_msg, stamp_to_seconds)
from lhd_smpc.nodes.qos import LATCHED_QOS, LATEST_QOS, sensor_qos
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, UInt8

JOINT = 'articulation_joint'
# Every topic of the graph (doc/architecture.md): its type and the QoS the nodes use.
TOPICS = {
    'odom': (Odometry, sensor_qos('reliable')),
    'odometry/filtered': (Odometry, sensor_qos('reliable')),
    'odometry/gated': (Odometry, sensor_qos('reliable')),
    'ground_truth/odom': (Odometry, sensor_qos('reliable')),
    'joint_states': (JointState, sensor_qos('reliable')),
    'slip_estimate': (TwistWithCovarianceStamped, LATEST_QOS),
    'true_slip': (Vector3Stamped, LATEST_QOS),
    'reference_path': (Path, LATCHED_QOS),
    'tracking_error': (Vector3Stamped, LATEST_QOS),
    'tracking_reference': (Path, LATEST_QOS),
    'goal_reached': (Bool, LATCHED_QOS),
    'cmd_articulation': (JointState, LATEST_QOS),
    'cmd_articulation_rate': (Float64, LATEST_QOS),
    'switching_mode': (UInt8, LATEST_QOS),
    'predicted_path': (Path, LATEST_QOS),
    '/diagnostics': (DiagnosticArray, 10),
    '/clock': (Clock, 10),
}
# Messages that only wrap one value: recorded as that value.
_SCALARS = (Bool, Float64, UInt8)


class _Direct:
    """A stand-in publisher that calls a subscriber's callback with each message."""

    def __init__(self, callback):
        self.publish = callback


class Driver:
    """
    A test node: publishes the inputs of the nodes under test and records their outputs.

    :param inputs: the topics it publishes (keys of :data:`TOPICS`), as ``pub[topic]``
    :param outputs: the topics it records, as ``received[topic]``: the messages, and of
        ``std_msgs`` scalars (Float64, UInt8, Bool) their ``data``
    :param pose_topic: where :meth:`send_pose` publishes the odometry (one of ``inputs``)
    :param reference_spacing: the time between the poses of :meth:`send_reference` [s]
    """

    def __init__(self, context, executor, inputs=(), outputs=(), name='driver',
                 pose_topic='odom', reference_spacing=0.2):
        self.node = Node(name, context=context)
        self.pose_topic = pose_topic
        self.reference_spacing = reference_spacing
        self.pub = {}
        for topic in inputs:
            kind, qos = TOPICS[topic]
            self.pub[topic] = self.node.create_publisher(kind, topic, qos)
        self.received = {}
        for topic in outputs:
            kind, qos = TOPICS[topic]
            self.received[topic] = []
            self.node.create_subscription(kind, topic, self._recorder(kind, topic), qos)
        executor.add_node(self.node)

    def deliver(self, callbacks):
        """
        Hand the messages of some topics straight to a node's callbacks instead of publishing.

        :param callbacks: ``{topic: callback}``; the ``send_*`` methods then call them in their
            order (no DDS in between: a test of the order in which the messages arrive)
        """
        for topic, callback in callbacks.items():
            self.pub[topic] = _Direct(callback)

    def _recorder(self, kind, topic):
        messages = self.received[topic]
        if kind in _SCALARS:
            return lambda msg: messages.append(msg.data)
        return messages.append

    def connected(self, *topics):
        """Return whether every publisher of ``topics`` (default: all) has a subscriber."""
        return all(self.pub[topic].get_subscription_count() > 0 for topic in topics or self.pub)

    def send_pose(self, stamp, x, y, theta, gamma=0.0, rate=0.0, speed=2.0, frame='odom',
                  joint=JOINT, slip=None, parts=('joint_states', 'odom')):
        """
        Publish a pose at ``stamp`` [s]: ``parts`` in order, after the slip estimate if given.

        ``odom`` is the odometry on :attr:`pose_topic` (front body pose, speed along the body),
        ``joint_states`` the articulation ``gamma`` [rad] and its rate [rad/s].

        :param slip: ``(beta, alpha)`` [rad] to publish first, or ``None``
        :return: the odometry message
        """
        odom = Odometry()
        odom.header.stamp = seconds_to_stamp(stamp)
        odom.header.frame_id = frame
        odom.child_frame_id = 'base_link'
        fill_pose(odom.pose.pose, x, y, theta)
        odom.twist.twist.linear.x = float(speed)
        joints = JointState(name=[joint], position=[float(gamma)], velocity=[float(rate)])
        joints.header.stamp = odom.header.stamp
        if slip is not None:
            self.send_slip(stamp, *slip)
        for part in parts:
            if part == 'joint_states':
                self.pub['joint_states'].publish(joints)
            else:
                self.pub[self.pose_topic].publish(odom)
        return odom

    def send_slip(self, stamp, beta, alpha):
        """Publish the slip estimate ``beta``, ``alpha`` [rad] at ``stamp`` [s]."""
        self.pub['slip_estimate'].publish(slip_estimate_msg(beta, alpha, None,
                                                            seconds_to_stamp(stamp), 'base_link'))

    def send_error(self, stamp, errors):
        """Publish tracking_error ``(e_d, e_h, e_c)`` at ``stamp`` [s]."""
        error = Vector3Stamped()
        error.header.stamp = seconds_to_stamp(stamp)
        error.header.frame_id = 'odom'
        error.vector.x, error.vector.y, error.vector.z = errors
        self.pub['tracking_error'].publish(error)

    def send_reference(self, stamp, x=0.0, poses=11):
        """Publish a tracking_reference along the x axis from ``x``, 0.4 m between poses."""
        xy = np.column_stack((x + 0.4 * np.arange(poses), np.zeros(poses)))
        self.pub['tracking_reference'].publish(path_to_msg(
            xy, np.zeros(poses), 'odom', seconds_to_stamp(stamp),
            spacing=self.reference_spacing))

    def send_mpc_inputs(self, stamp, errors=(0.1, 0.0, 0.0), gamma=0.0, slip=(0.01, 0.01),
                        x=0.0, y=0.1, poses=11, filtered_y=None):
        """
        Publish one complete switching_mpc input set at ``stamp`` [s] on a straight path along x.

        joint_states, odometry, the filtered pose if this driver publishes
        ``odometry/filtered`` (the slip EKF's, for pure pursuit: at ``filtered_y``, ``y`` if
        None), the slip estimate (``None``: none), the reference of ``poses`` poses and the
        tracking error, in this order.
        """
        odom = self.send_pose(stamp, x, y, 0.0, gamma)
        if 'odometry/filtered' in self.pub:
            odom.pose.pose.position.y = float(y if filtered_y is None else filtered_y)
            self.pub['odometry/filtered'].publish(odom)
        if slip is not None:
            self.send_slip(stamp, *slip)
        self.send_reference(stamp, x, poses)
        self.send_error(stamp, errors)

    def send_command(self, value, stamp=None):
        """Command ``value`` [rad/s] stamped ``stamp`` [s]; default the newest odometry's."""
        odom = self.received.get('odom')
        stamp = seconds_to_stamp(stamp) if stamp is not None else (
            odom[-1].header.stamp if odom else seconds_to_stamp(0.0))
        self.pub['cmd_articulation'].publish(articulation_command(value, stamp, JOINT))

    def stamps(self, topic='odom'):
        """Return the stamps [s] of the messages received on ``topic``."""
        return [stamp_to_seconds(m.header.stamp) for m in self.received[topic]]

    def at(self, stamp, topic):
        """Return the messages received on ``topic`` stamped ``stamp`` [s]."""
        return [m for m in self.received[topic]
                if abs(stamp_to_seconds(m.header.stamp) - stamp) < 1e-9]

    def status(self, name):
        """Return the newest ``/diagnostics`` status of ``name``: (level, message, values)."""
        for array in reversed(self.received['/diagnostics']):
            for status in array.status:
                if status.name == name:
                    return status.level, status.message, {v.key: v.value for v in status.values}
        return None

    def destroy(self, executor):
        """Remove the node from ``executor`` and destroy it."""
        executor.remove_node(self.node)
        self.node.destroy_node()
