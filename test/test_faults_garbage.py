"""
Faults, garbage: NaN, inf, malformed paths, bad quaternions, old stamps, broken JointStates.

Every consumer gets, over real topics, each of its inputs with NaN, +inf and -inf in every
floating-point field in turn (the fields are enumerated from the message definitions, so none is
forgotten). A field the node reads makes the message rejected: counted in its diagnostics with a
reason, and the stamp is not answered. A field it does not read (``position.z``, covariances,
the rest of the twist, JointState effort, ...) has no effect: the set is answered as usual.
Nothing the nodes publish is ever non-finite. The other garbage cases follow: empty, one-point
and duplicate-point paths, non-unit quaternions, stamps going backwards, JointStates without the
articulation joint or with array lengths that do not match the names, and finite but absurd
odometry (1e300 m, which overflows the core). Last, the simulator's
``joint_states`` velocity is the mean rate over the period, so the EKF does not gate a
measurement when the articulation reaches its bound within a period.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from lhd_smpc.nodes.conversions import (articulation_command, fill_pose, path_to_msg,
                                        seconds_to_stamp, slip_estimate_msg, stamp_to_seconds)
from lhd_smpc.nodes.kinematic_sim import KinematicSim
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.qos import LATCHED_QOS
from lhd_smpc.nodes.slip_estimator import SlipEstimator
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from lhd_smpc.nodes.tracking_error import TrackingError
from lhd_smpc.path import ReferencePath
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from topic_driver import TOPICS

BAD = (('nan', math.nan), ('inf', math.inf), ('minus_inf', -math.inf))
JOINT = 'articulation_joint'
DT = 0.2
LINE = ReferencePath.line((0.0, 0.0), (60.0, 0.0))

# Fields each consumer reads (the rest of a message is not looked at). '[]': every element.
ORIENTATION = {f'pose.orientation.{axis}' for axis in 'xyzw'}
ODOM_USED = {'pose.pose.position.x', 'pose.pose.position.y', 'twist.twist.linear.x'} | {
    'pose.' + name for name in ORIENTATION}
POSE_USED = {'pose.position.x', 'pose.position.y'} | ORIENTATION
USED = {
    ('tracking_error', 'odom'): ODOM_USED,
    ('tracking_error', 'joint_states'): {'position[]'},
    ('tracking_error', 'slip_estimate'): {'twist.twist.linear.x', 'twist.twist.linear.y'},
    ('tracking_error', 'reference_path'): POSE_USED,
    ('slip_estimator', 'odom'): ODOM_USED,
    ('slip_estimator', 'joint_states'): {'position[]', 'velocity[]'},
    ('switching_mpc', 'tracking_error'): {'vector.x', 'vector.y', 'vector.z'},
    ('switching_mpc', 'tracking_reference'): POSE_USED,
    ('switching_mpc', 'joint_states'): {'position[]'},
    ('switching_mpc', 'odom'): ODOM_USED,
    ('switching_mpc', 'slip_estimate'): {'twist.twist.linear.x', 'twist.twist.linear.y'},
}


# ------------------------------------------------------------------------------ message tools
def float_fields(msg, prefix=''):
    """Return the path of every floating-point field of a message, recursively."""
    paths = []
    for name, kind in msg.get_fields_and_field_types().items():
        if kind in ('double', 'float'):
            paths.append(prefix + name)
        elif kind.startswith(('double[', 'float[', 'sequence<double', 'sequence<float')):
            paths.append(f'{prefix}{name}[]')
        elif '/' in kind and not kind.startswith('sequence<'):
            paths += float_fields(getattr(msg, name), f'{prefix}{name}.')
    return paths


def set_field(msg, path, value):
    """Set the field at ``path`` (every element for ``name[]``) to ``value``; return ``msg``."""
    *parents, leaf = path.split('.')
    target = msg
    for name in parents:
        target = getattr(target, name)
    if leaf.endswith('[]'):
        name = leaf[:-2]
        setattr(target, name, [value] * len(getattr(target, name)))
    else:
        setattr(target, leaf, value)
    return msg


def non_finite(msg, prefix=''):
    """Return the paths of the non-finite floating-point values in a message (recursively)."""
    found = []
    for name, kind in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        if kind in ('double', 'float'):
            if not math.isfinite(value):
                found.append(prefix + name)
        elif kind.startswith(('double[', 'float[', 'sequence<double', 'sequence<float')):
            if not all(math.isfinite(v) for v in value):
                found.append(prefix + name)
        elif kind.startswith('sequence<') and '/' in kind:
            for index, item in enumerate(value):
                found += non_finite(item, f'{prefix}{name}[{index}].')
        elif '/' in kind:
            found += non_finite(value, f'{prefix}{name}.')
    return found


def odom_msg(stamp, x, y, theta, speed=2.0):
    """Return a good Odometry at ``stamp`` [s]."""
    msg = Odometry()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = 'odom'
    msg.child_frame_id = 'base_link'
    fill_pose(msg.pose.pose, x, y, theta)
    msg.pose.covariance = [0.0] * 36
    msg.twist.twist.linear.x = speed
    return msg


def joint_msg(stamp, gamma=0.0, rate=0.0, names=(JOINT,), effort=True):
    """Return a good JointState at ``stamp`` [s] (other joints at 0)."""
    msg = JointState(name=list(names))
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.position = [gamma if name == JOINT else 0.0 for name in names]
    msg.velocity = [rate if name == JOINT else 0.0 for name in names]
    if effort:
        msg.effort = [0.0] * len(names)
    return msg


def slip_msg(stamp, beta, alpha):
    """Return a slip estimate at ``stamp`` [s]."""
    return slip_estimate_msg(beta, alpha, [[1e-4, 0.0], [0.0, 1e-4]], seconds_to_stamp(stamp),
                             'base_link')


def vector_msg(stamp, x=0.0, y=0.0, z=0.0, frame='odom'):
    """Return a Vector3Stamped at ``stamp`` [s]."""
    msg = Vector3Stamped()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame
    msg.vector.x, msg.vector.y, msg.vector.z = float(x), float(y), float(z)
    return msg


def command(u, stamp):
    """Return the articulation command ``u`` answering the state stamped ``stamp`` [s]."""
    return articulation_command(u, seconds_to_stamp(stamp), JOINT)


def line_reference(stamp, x0, count=11):
    """Return a straight tracking_reference along x from ``x0``, 0.4 m apart."""
    xy = np.column_stack((x0 + 0.4 * np.arange(count), np.zeros(count)))
    return path_to_msg(xy, np.zeros(count), 'odom', seconds_to_stamp(stamp), spacing=0.2)


def line_path_msg():
    """Return the 60 m straight reference path along x, 0.5 m spacing."""
    xy, yaw = LINE.sample(0.5)
    return path_to_msg(xy, yaw, 'odom', seconds_to_stamp(0.0))


# ------------------------------------------------------------------------------------ harness
OUTPUTS = {
    'tracking_error': ('tracking_error', 'tracking_reference'),
    'slip_estimator': ('slip_estimate',),
    'switching_mpc': ('cmd_articulation_rate', 'switching_mode', 'predicted_path'),
    'kinematic_sim': ('odom', 'joint_states', 'true_slip', 'ground_truth/odom'),
}


class Harness:
    """One node under test, publishers of its inputs, every output recorded."""

    def __init__(self, context, executor, node, inputs):
        self.node = node
        self.driver = Node('garbage_driver', context=context)
        self.pub = {topic: self.driver.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                    for topic in inputs}
        self.out = {}
        for topic in OUTPUTS[node.get_name()]:
            self.out[topic] = []
            kind, qos = TOPICS[topic]
            self.driver.create_subscription(kind, topic, self.out[topic].append, qos)
        self.diagnostics = []
        self.driver.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                        10)
        executor.add_node(node)
        executor.add_node(self.driver)
        self.executor = executor

    def connected(self):
        """Return whether every input and output is matched."""
        return (all(pub.get_subscription_count() > 0 for pub in self.pub.values())
                and all(self.node.count_subscribers(topic) > 0 for topic in self.out))

    def answered(self, topic, stamp):
        """Return whether ``topic`` carried a message stamped ``stamp`` [s]."""
        return any(abs(stamp_to_seconds(m.header.stamp) - stamp) < 1e-9 for m in self.out[topic])

    def non_finite_outputs(self):
        """Return ``['topic: field']`` for every non-finite value published by the node."""
        return [f'{topic}: {field}' for topic, messages in self.out.items()
                for msg in messages for field in non_finite(msg)]

    def reported(self, kind, published=True):
        """
        Return whether the node's diagnostics carry a count and a reason for ``kind``.

        ``published``: as received on /diagnostics (1 Hz); else the status it publishes next.
        """
        name = self.node.get_name()
        statuses = ([status for array in self.diagnostics for status in array.status]
                    if published else [self.node.diagnostics.status()])
        for status in statuses:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == name and int(values.get(f'rejected.{kind}', 0)) > 0 \
                    and values.get(f'rejected.{kind}.last_reason'):
                return True
        return False

    def destroy(self):
        for node in (self.driver, self.node):
            self.executor.remove_node(node)
            node.destroy_node()


class Step:
    """A counter of fresh stamps and positions along the line: one control period per step."""

    def __init__(self, start=1.0):
        self.k = 0
        self.start = start

    def advance(self):
        """Return ``(stamp, x)`` of the next step."""
        self.k += 1
        return self.start + DT * self.k, 2.0 + 2.0 * DT * self.k


def _field_cases(node_name, topic, template):
    used = USED[(node_name, topic)]
    fields = float_fields(template)
    assert used <= set(fields), used - set(fields)
    return [(field, label, value, field in used) for field in fields for label, value in BAD]


# ------------------------------------------------------------------- tracking_error, per field
def _tracking_error(context, executor, spin_until):
    node = TrackingError(context=context, parameter_overrides=[
        Parameter('wait_for_slip', value=True), Parameter('sync_tolerance', value=0.0),
        Parameter('pose_source', value='raw')])
    harness = Harness(context, executor, node, ('reference_path', 'odom', 'joint_states',
                                                'slip_estimate'))
    harness.pub['reference_path'].publish(line_path_msg())
    assert spin_until(lambda: harness.connected() and node.path is not None)
    return node, harness


def _send_tracking_set(harness, stamp, x, garbage=None):
    """Publish slip, joint_states and odom at ``stamp``; ``garbage = (topic, msg)`` replaces."""
    messages = {'slip_estimate': slip_msg(stamp, 0.01, 0.01),
                'joint_states': joint_msg(stamp), 'odom': odom_msg(stamp, x, 0.2, 0.0)}
    if garbage is not None:
        messages[garbage[0]] = garbage[1]
    for topic in ('slip_estimate', 'joint_states', 'odom'):
        harness.pub[topic].publish(messages[topic])


TEMPLATES = {'odom': lambda t, x: odom_msg(t, x, 0.2, 0.0),
             'joint_states': lambda t, x: joint_msg(t),
             'slip_estimate': lambda t, x: slip_msg(t, 0.01, 0.01)}


@pytest.mark.parametrize('topic', ['odom', 'joint_states', 'slip_estimate'])
def test_tracking_error_rejects_non_finite_read_fields_and_ignores_the_rest(
        context, executor, spin_until, topic):
    node, harness = _tracking_error(context, executor, spin_until)
    step = Step()
    garbage_stamps = []
    try:
        problems = []
        for field, label, value, used in _field_cases('tracking_error', topic,
                                                      TEMPLATES[topic](0.0, 0.0)):
            stamp, x = step.advance()
            before = node.diagnostics.rejected[topic]
            _send_tracking_set(harness, stamp, x, (topic, set_field(
                TEMPLATES[topic](stamp, x), field, value)))
            if used:
                garbage_stamps.append(stamp)
                if not spin_until(lambda: node.diagnostics.rejected[topic] > before):
                    problems.append(f'{field}={label}: not rejected')
                elif not node.diagnostics.reasons[topic]:
                    problems.append(f'{field}={label}: rejected without a reason')
            elif not spin_until(lambda: harness.answered('tracking_error', stamp)):
                problems.append(f'{field}={label} (not read): the set was not answered')
            elif node.diagnostics.rejected[topic] != before:
                problems.append(f'{field}={label} (not read): counted as rejected')
        stamp, x = step.advance()
        _send_tracking_set(harness, stamp, x)
        assert spin_until(lambda: harness.answered('tracking_error', stamp))
        assert not problems, '\n'.join(problems)
        assert not [s for s in garbage_stamps if harness.answered('tracking_error', s)]
        assert not harness.non_finite_outputs()
        assert spin_until(lambda: harness.reported(topic, published=topic == 'odom'), 3.0)
    finally:
        harness.destroy()


def test_tracking_error_rejects_non_finite_paths_and_keeps_the_last_good_one(
        context, executor, spin_until):
    node, harness = _tracking_error(context, executor, spin_until)
    step = Step()
    try:
        problems = []
        template = line_path_msg()
        for field, label, value, used in _field_cases('tracking_error', 'reference_path',
                                                      template.poses[0]):
            path = line_path_msg()
            set_field(path.poses[len(path.poses) // 2], field, value)
            before, count = node.path, node.diagnostics.rejected['reference_path']
            taken = node.paths_received
            harness.pub['reference_path'].publish(path)
            if used:
                if not spin_until(lambda: node.diagnostics.rejected['reference_path'] > count):
                    problems.append(f'{field}={label}: not rejected')
                elif node.path is not before or node.paths_received != taken:
                    problems.append(f'{field}={label}: the path was replaced')
            # Not read: taken, and the same path as before (so the progress is kept).
            elif not spin_until(lambda: node.paths_received > taken):
                problems.append(f'{field}={label} (not read): the path was not taken')
            elif node.path is not before or node.diagnostics.rejected['reference_path'] > count:
                problems.append(f'{field}={label} (not read): not the same path')
        assert not problems, '\n'.join(problems)
        assert 'non-finite' in node.diagnostics.reasons['reference_path'] or \
            'quaternion' in node.diagnostics.reasons['reference_path']
        # The last good path is in force: a pose 0.2 m left of it is answered with e_d = 0.2.
        stamp, x = step.advance()
        _send_tracking_set(harness, stamp, x)
        assert spin_until(lambda: harness.answered('tracking_error', stamp))
        assert harness.out['tracking_error'][-1].vector.x == pytest.approx(0.2, abs=1e-9)
        assert node.path.length == pytest.approx(60.0)
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


# ------------------------------------------------------------------- slip_estimator, per field
SLIP_TEMPLATES = {'odom': lambda t, x: odom_msg(t, x, 0.0, 0.0),
                  'joint_states': lambda t, x: joint_msg(t)}


@pytest.mark.parametrize('topic', ['odom', 'joint_states'])
def test_slip_estimator_rejects_non_finite_read_fields_and_ignores_the_rest(
        context, executor, spin_until, topic):
    node = SlipEstimator(context=context, parameter_overrides=[
        Parameter('sync_tolerance', value=0.0)])
    harness = Harness(context, executor, node, ('odom', 'joint_states'))
    step = Step()
    garbage_stamps = []

    def send(stamp, x, garbage=None):
        messages = {'joint_states': joint_msg(stamp), 'odom': odom_msg(stamp, x, 0.0, 0.0)}
        if garbage is not None:
            messages[topic] = garbage
        harness.pub['joint_states'].publish(messages['joint_states'])
        harness.pub['odom'].publish(messages['odom'])

    try:
        assert spin_until(harness.connected)
        problems = []
        for field, label, value, used in _field_cases('slip_estimator', topic,
                                                      SLIP_TEMPLATES[topic](0.0, 0.0)):
            stamp, x = step.advance()
            before = node.diagnostics.rejected[topic]
            send(stamp, x, set_field(SLIP_TEMPLATES[topic](stamp, x), field, value))
            if used:
                garbage_stamps.append(stamp)
                if not spin_until(lambda: node.diagnostics.rejected[topic] > before):
                    problems.append(f'{field}={label}: not rejected')
            elif not spin_until(lambda: harness.answered('slip_estimate', stamp)):
                problems.append(f'{field}={label} (not read): the set was not answered')
        stamp, x = step.advance()
        send(stamp, x)
        assert spin_until(lambda: harness.answered('slip_estimate', stamp))
        assert not problems, '\n'.join(problems)
        assert not [s for s in garbage_stamps if harness.answered('slip_estimate', s)]
        assert not harness.non_finite_outputs()
        # The straight, slip-free drive was never gated: the garbage did not reach the filter.
        assert node.diagnostics.rejected['gate'] == 0
        assert spin_until(lambda: harness.reported(topic, published=topic == 'odom'), 3.0)
    finally:
        harness.destroy()


# -------------------------------------------------------------------- switching_mpc, per field
def _mpc(context, executor, spin_until, trigger='input'):
    node = SwitchingMpc(context=context, parameter_overrides=[
        Parameter('trigger', value=trigger), Parameter('wait_for_slip', value=True),
        Parameter('sync_tolerance', value=0.0)])
    harness = Harness(context, executor, node, ('tracking_error', 'tracking_reference',
                                                'joint_states', 'odom', 'slip_estimate'))
    assert spin_until(harness.connected)
    return node, harness


MPC_TEMPLATES = {'tracking_error': lambda t, x: vector_msg(t, 0.2, 0.0, 0.0),
                 'tracking_reference': lambda t, x: line_reference(t, x),
                 'joint_states': lambda t, x: joint_msg(t),
                 'odom': lambda t, x: odom_msg(t, x, 0.2, 0.0),
                 'slip_estimate': lambda t, x: slip_msg(t, 0.01, 0.01)}
MPC_ORDER = ('slip_estimate', 'joint_states', 'odom', 'tracking_reference', 'tracking_error')


def _send_mpc_set(harness, stamp, x, garbage=None):
    messages = {topic: make(stamp, x) for topic, make in MPC_TEMPLATES.items()}
    if garbage is not None:
        messages[garbage[0]] = garbage[1]
    for topic in MPC_ORDER:
        harness.pub[topic].publish(messages[topic])


@pytest.mark.parametrize('trigger', ['input', 'event'])
@pytest.mark.parametrize('topic', MPC_ORDER)
def test_switching_mpc_rejects_non_finite_read_fields_and_ignores_the_rest(
        context, executor, spin_until, topic, trigger):
    node, harness = _mpc(context, executor, spin_until, trigger)
    step = Step()
    garbage_stamps = []
    try:
        problems = []
        template = MPC_TEMPLATES[topic](0.0, 0.0)
        if topic == 'tracking_reference':
            cases = _field_cases('switching_mpc', topic, template.poses[0])
        else:
            cases = _field_cases('switching_mpc', topic, template)
        for field, label, value, used in cases:
            stamp, x = step.advance()
            before = node.diagnostics.rejected[topic]
            msg = MPC_TEMPLATES[topic](stamp, x)
            set_field(msg.poses[5] if topic == 'tracking_reference' else msg, field, value)
            _send_mpc_set(harness, stamp, x, (topic, msg))
            if used:
                garbage_stamps.append(stamp)
                if not spin_until(lambda: node.diagnostics.rejected[topic] > before):
                    problems.append(f'{field}={label}: not rejected')
            elif not spin_until(lambda: harness.answered('predicted_path', stamp)):
                problems.append(f'{field}={label} (not read): the set was not answered')
        stamp, x = step.advance()
        _send_mpc_set(harness, stamp, x)
        assert spin_until(lambda: harness.answered('predicted_path', stamp))
        assert not problems, '\n'.join(problems)
        assert not [s for s in garbage_stamps if harness.answered('predicted_path', s)]
        assert not harness.non_finite_outputs()
        assert all(math.isfinite(m.data) for m in harness.out['cmd_articulation_rate'])
        assert spin_until(lambda: harness.reported(
            topic, published=topic == 'tracking_error'), 3.0)
    finally:
        harness.destroy()


# -------------------------------------------------------------------------- kinematic_sim
def test_kinematic_sim_rejects_non_finite_commands_and_saturates_huge_ones(
        context, executor, spin_until):
    node = KinematicSim(context=context, parameter_overrides=[
        Parameter('start_time', value=5.0), Parameter('resend_period', value=0.05)])
    harness = Harness(context, executor, node, ('cmd_articulation',))
    try:
        assert spin_until(lambda: harness.connected() and harness.out['odom'])
        state = node.sim.state
        for count, (_, value) in enumerate(BAD, start=1):
            harness.pub['cmd_articulation'].publish(command(value, 5.0))
            assert spin_until(lambda: node.diagnostics.rejected['command'] == count)
        assert 'non-finite' in node.diagnostics.reasons['command']
        np.testing.assert_array_equal(node.sim.state, state)
        assert node.steps == 0 and node.sim.time == 0.0
        # A huge but finite command is no garbage: saturated at gamma_rate_max.
        harness.pub['cmd_articulation'].publish(command(1e308, 5.0))
        assert spin_until(lambda: harness.answered('joint_states', 5.2))
        joints = [m for m in harness.out['joint_states'] if m.header.stamp ==
                  seconds_to_stamp(5.2)][0]
        assert joints.velocity[0] == pytest.approx(0.5)
        assert node.saturated == 1
        assert not harness.non_finite_outputs()
        assert spin_until(lambda: harness.reported('command'), 3.0)
    finally:
        harness.destroy()


# -------------------------------------------------------------------------------- paths
def test_tracking_error_path_garbage(context, executor, spin_until):
    node, harness = _tracking_error(context, executor, spin_until)
    step = Step()
    try:
        good = node.path
        xy, yaw = LINE.sample(0.5)
        cases = {
            'empty': (path_to_msg(np.zeros((0, 2)), np.zeros(0), 'odom', seconds_to_stamp(0.0)),
                      'empty'),
            'one_point': (path_to_msg(xy[:1], yaw[:1], 'odom', seconds_to_stamp(0.0)),
                          'two distinct'),
            'all_points_equal': (path_to_msg(np.repeat(xy[:1], 5, axis=0), np.zeros(5), 'odom',
                                             seconds_to_stamp(0.0)), 'two distinct'),
            'non_unit_quaternion': (line_path_msg(), 'quaternion'),
            'zero_quaternion': (line_path_msg(), 'quaternion'),
            'no_frame': (line_path_msg(), 'frame_id'),
        }
        cases['non_unit_quaternion'][0].poses[3].pose.orientation.w = 0.5
        orientation = cases['zero_quaternion'][0].poses[7].pose.orientation
        orientation.x = orientation.y = orientation.z = orientation.w = 0.0
        cases['no_frame'][0].header.frame_id = ''
        for name, (msg, reason) in cases.items():
            count = node.diagnostics.rejected['reference_path']
            harness.pub['reference_path'].publish(msg)
            assert spin_until(lambda: node.diagnostics.rejected['reference_path'] > count), name
            assert reason in node.diagnostics.reasons['reference_path'], name
            assert node.path is good, name
        # Duplicate points (every pose twice, the end three times): taken, the duplicates
        # dropped, the same path as without them.
        twice = np.repeat(np.arange(len(xy)), 2).tolist() + [len(xy) - 1]
        harness.pub['reference_path'].publish(path_to_msg(xy[twice], yaw[twice], 'odom',
                                                          seconds_to_stamp(0.0)))
        assert spin_until(lambda: node.path is not good)
        assert node.path.length == pytest.approx(good.length, abs=1e-9)
        stamp, x = step.advance()
        _send_tracking_set(harness, stamp, x)
        assert spin_until(lambda: harness.answered('tracking_error', stamp)
                          and harness.answered('tracking_reference', stamp))
        assert harness.out['tracking_error'][-1].vector.x == pytest.approx(0.2, abs=1e-9)
        assert len(harness.out['tracking_reference'][-1].poses) == 11
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


def test_switching_mpc_reference_garbage(context, executor, spin_until):
    node, harness = _mpc(context, executor, spin_until)
    step = Step()
    try:
        cases = {'empty': (line_reference(0.0, 0.0, count=0), 'need N_p + 1'),
                 'one_point': (line_reference(0.0, 0.0, count=1), 'need N_p + 1'),
                 'non_unit_quaternion': (line_reference(0.0, 0.0), 'quaternion'),
                 'zero_quaternion': (line_reference(0.0, 0.0), 'quaternion')}
        cases['non_unit_quaternion'][0].poses[4].pose.orientation.w = 2.0
        orientation = cases['zero_quaternion'][0].poses[0].pose.orientation
        orientation.z = orientation.w = 0.0
        for name, (msg, reason) in cases.items():
            stamp, x = step.advance()
            msg.header.stamp = seconds_to_stamp(stamp)
            count = node.diagnostics.rejected['tracking_reference']
            _send_mpc_set(harness, stamp, x, ('tracking_reference', msg))
            assert spin_until(lambda: node.diagnostics.rejected['tracking_reference'] > count), \
                name
            assert reason in node.diagnostics.reasons['tracking_reference'], name
            assert not harness.answered('predicted_path', stamp), name
        # Duplicate points, as the preview clamped at the end of an open path repeats the end:
        # taken, the curvature of a repeated point is that of the interval before.
        for repeated in (4, 11):
            stamp, x = step.advance()
            xy = np.column_stack((x + 0.4 * np.minimum(np.arange(11), 10 - repeated + 1),
                                  np.zeros(11)))
            msg = path_to_msg(xy, np.zeros(11), 'odom', seconds_to_stamp(stamp), spacing=0.2)
            _send_mpc_set(harness, stamp, x, ('tracking_reference', msg))
            assert spin_until(lambda: harness.answered('predicted_path', stamp)), repeated
        assert all(math.isfinite(m.data) for m in harness.out['cmd_articulation_rate'])
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


# ------------------------------------------------------------------------- quaternions
QUATERNIONS = [
    ('half', (0.0, 0.0, 0.0, 0.5), False),
    ('zero', (0.0, 0.0, 0.0, 0.0), False),
    ('norm_1.01', (0.0, 0.0, 0.0, 1.01), False),
    ('norm_1.0001', (0.0, 0.0, 0.0, 1.0001), True),  # float32 round-off: within tolerance
]


def _quaternion_odom(stamp, x, quaternion):
    msg = odom_msg(stamp, x, 0.2, 0.0)
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = quaternion
    return msg


def _consumer(context, executor, spin_until, node_name):
    """Return ``(node, harness, send(stamp, x, odom=None), output topic)`` of an odom consumer."""
    if node_name == 'tracking_error':
        node, harness = _tracking_error(context, executor, spin_until)

        def send(stamp, x, odom=None, joints=None):
            garbage = None if odom is None else ('odom', odom)
            garbage = garbage if joints is None else ('joint_states', joints)
            _send_tracking_set(harness, stamp, x, garbage)
        return node, harness, send, 'tracking_error'
    if node_name == 'switching_mpc':
        node, harness = _mpc(context, executor, spin_until)

        def send(stamp, x, odom=None, joints=None):
            garbage = None if odom is None else ('odom', odom)
            garbage = garbage if joints is None else ('joint_states', joints)
            _send_mpc_set(harness, stamp, x, garbage)
        return node, harness, send, 'predicted_path'
    node = SlipEstimator(context=context, parameter_overrides=[
        Parameter('sync_tolerance', value=0.0)])
    harness = Harness(context, executor, node, ('odom', 'joint_states'))
    assert spin_until(harness.connected)

    def send(stamp, x, odom=None, joints=None):
        harness.pub['joint_states'].publish(joint_msg(stamp) if joints is None else joints)
        harness.pub['odom'].publish(odom_msg(stamp, x, 0.0, 0.0) if odom is None else odom)
    return node, harness, send, 'slip_estimate'


CONSUMERS = ('tracking_error', 'slip_estimator', 'switching_mpc')


@pytest.mark.parametrize('node_name', CONSUMERS)
def test_non_unit_quaternions_in_odom_are_rejected(context, executor, spin_until, node_name):
    node, harness, send, output = _consumer(context, executor, spin_until, node_name)
    step = Step()
    try:
        for name, quaternion, accepted in QUATERNIONS:
            stamp, x = step.advance()
            count = node.diagnostics.rejected['odom']
            odom = _quaternion_odom(stamp, x, quaternion)
            if node_name == 'slip_estimator':
                odom.pose.pose.position.y = 0.0
            send(stamp, x, odom=odom)
            if accepted:
                assert spin_until(lambda: harness.answered(output, stamp)), name
            else:
                assert spin_until(lambda: node.diagnostics.rejected['odom'] > count), name
                assert 'quaternion' in node.diagnostics.reasons['odom'], name
                assert not harness.answered(output, stamp), name
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


@pytest.mark.parametrize('node_name', CONSUMERS)
def test_huge_finite_odometry_is_rejected_as_implausible(context, executor, spin_until,
                                                         node_name):
    node, harness, send, output = _consumer(context, executor, spin_until, node_name)
    step = Step()
    try:
        for position, speed in ((1e300, 1e300), (-1e300, 2.0), (1e154, 2.0), (1e20, 1e20),
                                (2e8, 2.0), (None, 60.0), (None, -1e20)):
            stamp, x = step.advance()
            count = node.diagnostics.rejected['odom']
            where = x if position is None else position
            send(stamp, x, odom=odom_msg(stamp, where, 0.0 if position is None else where, 0.0,
                                         speed=speed))
            assert spin_until(lambda: node.diagnostics.rejected['odom'] > count), position
            assert 'implausible' in node.diagnostics.reasons['odom'], position
            assert not harness.answered(output, stamp)
        stamp, x = step.advance()
        send(stamp, x)
        assert spin_until(lambda: harness.answered(output, stamp))
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


@pytest.mark.parametrize('errors', [(2e30, 0.0, 0.0), (0.0, 1e308, 0.0), (0.0, 0.0, 1e308)])
def test_switching_mpc_refuses_huge_finite_tracking_errors_commands_zero_and_says_so(
        context, executor, spin_until, errors):
    node, harness = _mpc(context, executor, spin_until)
    step = Step()
    try:
        stamp, x = step.advance()
        _send_mpc_set(harness, stamp, x)
        assert spin_until(lambda: harness.answered('predicted_path', stamp))
        assert node.last_command != 0.0 and node.diagnostics.level == 'OK'
        stamp, x = step.advance()
        commands = len(harness.out['cmd_articulation_rate'])
        _send_mpc_set(harness, stamp, x, ('tracking_error', vector_msg(stamp, *errors)))
        assert spin_until(lambda: len(harness.out['cmd_articulation_rate']) > commands)
        assert harness.out['cmd_articulation_rate'][-1].data == 0.0
        assert node.diagnostics.rejected['control'] == 1
        assert 'implausible' in node.diagnostics.reasons['control']
        assert node.diagnostics.level == 'ERROR' and 'commanded 0.0' in node.diagnostics.message
        assert not harness.answered('predicted_path', stamp)
        stamp, x = step.advance()
        _send_mpc_set(harness, stamp, x)
        assert spin_until(lambda: harness.answered('predicted_path', stamp))
        assert node.diagnostics.level == 'OK'
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


@pytest.mark.parametrize('node_name', ['tracking_error', 'switching_mpc'])
def test_an_implausible_slip_estimate_is_rejected(context, executor, spin_until, node_name):
    if node_name == 'tracking_error':
        node, harness = _tracking_error(context, executor, spin_until)
    else:
        node, harness = _mpc(context, executor, spin_until)
    try:
        for beta, alpha in ((math.pi / 2, 0.0), (0.01, -10.0)):
            count = node.diagnostics.rejected['slip_estimate']
            harness.pub['slip_estimate'].publish(slip_msg(1.0, beta, alpha))
            assert spin_until(lambda: node.diagnostics.rejected['slip_estimate'] > count)
            assert 'implausible' in node.diagnostics.reasons['slip_estimate']
    finally:
        harness.destroy()


# -------------------------------------------------------------------- stamps going backwards
def test_tracking_error_drops_stamps_going_backwards(context, executor, spin_until):
    node, harness = _tracking_error(context, executor, spin_until)
    try:
        _send_tracking_set(harness, 3.0, 4.0)
        assert spin_until(lambda: harness.answered('tracking_error', 3.0))
        for topic in ('slip_estimate', 'joint_states', 'odom'):
            count = node.diagnostics.rejected[topic]
            harness.pub[topic].publish(TEMPLATES[topic](2.0, 3.0))
            assert spin_until(lambda: node.diagnostics.rejected[topic] > count), topic
            assert 'out of order' in node.diagnostics.reasons[topic], topic
        _send_tracking_set(harness, 2.8, 3.8)  # a whole set from the past: not answered
        assert spin_until(lambda: node.diagnostics.rejected['odom'] >= 2)
        _send_tracking_set(harness, 3.2, 4.4)
        assert spin_until(lambda: harness.answered('tracking_error', 3.2))
        assert not harness.answered('tracking_error', 2.0)
        assert not harness.answered('tracking_error', 2.8)
        stamps = [stamp_to_seconds(m.header.stamp) for m in harness.out['tracking_error']]
        assert stamps == sorted(stamps)
    finally:
        harness.destroy()


def test_slip_estimator_drops_stamps_going_backwards(context, executor, spin_until):
    node = SlipEstimator(context=context, parameter_overrides=[
        Parameter('sync_tolerance', value=0.0)])
    harness = Harness(context, executor, node, ('odom', 'joint_states'))
    try:
        assert spin_until(harness.connected)
        harness.pub['joint_states'].publish(joint_msg(3.0))
        harness.pub['odom'].publish(odom_msg(3.0, 6.0, 0.0, 0.0))
        assert spin_until(lambda: harness.answered('slip_estimate', 3.0))
        for topic, msg in (('joint_states', joint_msg(2.0)),
                           ('odom', odom_msg(2.0, 4.0, 0.0, 0.0))):
            count = node.diagnostics.rejected['out_of_order']
            harness.pub[topic].publish(msg)
            assert spin_until(lambda: node.diagnostics.rejected['out_of_order'] > count), topic
            assert topic in node.diagnostics.reasons['out_of_order']
        harness.pub['joint_states'].publish(joint_msg(3.2))
        harness.pub['odom'].publish(odom_msg(3.2, 6.4, 0.0, 0.0))
        assert spin_until(lambda: harness.answered('slip_estimate', 3.2))
        assert not harness.answered('slip_estimate', 2.0)
        assert node.diagnostics.rejected['gate'] == 0
    finally:
        harness.destroy()


@pytest.mark.parametrize('trigger', ['input', 'event'])
def test_switching_mpc_drops_stamps_going_backwards(context, executor, spin_until, trigger):
    node, harness = _mpc(context, executor, spin_until, trigger)
    try:
        _send_mpc_set(harness, 3.0, 4.0)
        assert spin_until(lambda: harness.answered('predicted_path', 3.0))
        problems = []
        for topic in MPC_ORDER:
            count = sum(node.diagnostics.rejected.values())
            harness.pub[topic].publish(MPC_TEMPLATES[topic](2.0, 2.0))
            if not spin_until(lambda: sum(node.diagnostics.rejected.values()) > count, 0.3):
                problems.append(f'{topic}: an older stamp was not rejected')
            if node.latest[topic][0] != pytest.approx(3.0):
                problems.append(f'{topic}: the older stamp replaced the newest')
        assert not problems, '\n'.join(problems)
    finally:
        harness.destroy()


# -------------------------------------------------------------------------- JointState
def _joint_cases():
    missing = joint_msg(0.0, names=('steering_joint',))
    short_position = joint_msg(0.0, names=(JOINT, 'boom_joint'))
    short_position.position = [0.1]
    long_velocity = joint_msg(0.0)
    long_velocity.velocity = [0.0, 0.0]
    short_effort = joint_msg(0.0, names=(JOINT, 'boom_joint'))
    short_effort.effort = [0.0]
    twice = joint_msg(0.0, names=(JOINT, JOINT))
    no_position = joint_msg(0.0)
    no_position.position = []
    return {'no_articulation_joint': (missing, JOINT), 'position_shorter_than_name':
            (short_position, 'position'), 'velocity_longer_than_name': (long_velocity, 'velocity'),
            'effort_shorter_than_name': (short_effort, 'effort'),
            'joint_named_twice': (twice, 'times'), 'empty_position': (no_position, 'position')}


@pytest.mark.parametrize('node_name, case', [
    pytest.param(node_name, case, id=f'{node_name}-{case}')
    for node_name in CONSUMERS for case in _joint_cases()])
def test_malformed_joint_states_are_rejected(context, executor, spin_until, node_name, case):
    node, harness, send, output = _consumer(context, executor, spin_until, node_name)
    try:
        msg, word = _joint_cases()[case]
        msg.header.stamp = seconds_to_stamp(1.2)
        send(1.2, 2.4, joints=msg)
        assert spin_until(lambda: node.diagnostics.rejected['joint_states'] == 1, 1.0)
        assert word in node.diagnostics.reasons['joint_states']
        send(1.4, 2.8)
        assert spin_until(lambda: harness.answered(output, 1.4))
        assert not harness.answered(output, 1.2)
    finally:
        harness.destroy()


@pytest.mark.parametrize('node_name', CONSUMERS)
def test_other_joints_with_garbage_do_not_matter(context, executor, spin_until, node_name):
    node, harness, send, output = _consumer(context, executor, spin_until, node_name)
    msg = joint_msg(1.2, gamma=0.05, names=('boom_joint', JOINT, 'bucket_joint'))
    msg.position = [math.nan, 0.05, math.inf]
    msg.velocity = [math.inf, 0.0, math.nan]
    try:
        send(1.2, 2.4, joints=msg)
        assert spin_until(lambda: harness.answered(output, 1.2))
        assert node.diagnostics.rejected['joint_states'] == 0
        assert not harness.non_finite_outputs()
    finally:
        harness.destroy()


# ------------------------------------------------- the simulator's rate at the articulation bound
def test_joint_states_velocity_is_the_mean_rate_so_the_ekf_does_not_gate_at_the_bound(
        context, executor, spin_until):
    sim = KinematicSim(context=context, parameter_overrides=[
        Parameter('start_time', value=0.0), Parameter('resend_period', value=0.05),
        Parameter('slip.type', value='constant'), Parameter('slip.beta', value=[0.02]),
        Parameter('initial.articulation', value=0.7)])
    harness = Harness(context, executor, sim, ('cmd_articulation',))
    estimator = SlipEstimator(context=context, parameter_overrides=[
        Parameter('sync_tolerance', value=0.0)])
    executor.add_node(estimator)
    try:
        assert spin_until(lambda: harness.connected() and estimator.published > 0)
        # 0.5 rad/s from 0.7 rad hits the bound 0.785 after 0.17 s of the 0.2 s period.
        for k in range(1, 6):
            harness.pub['cmd_articulation'].publish(command(0.5, 0.2 * (k - 1)))
            assert spin_until(lambda: harness.answered('joint_states', 0.2 * k)
                              and estimator.published > k), k
        truth = {round(stamp_to_seconds(m.header.stamp), 6): m.position[0]
                 for m in harness.out['joint_states']}
        velocity = {round(stamp_to_seconds(m.header.stamp), 6): m.velocity[0]
                    for m in harness.out['joint_states']}
        assert velocity[0.2] == pytest.approx((truth[0.2] - 0.7) / 0.2, abs=1e-9)
        assert 0.0 < velocity[0.2] < 0.5
        assert truth[0.2] == pytest.approx(0.785)
        assert velocity[0.4] == 0.0 and velocity[1.0] == 0.0
        assert estimator.diagnostics.rejected['gate'] == 0
    finally:
        harness.destroy()
        executor.remove_node(estimator)
        estimator.destroy_node()


# --------------------------------------------------------------------- path_planner waypoints
def test_path_planner_waypoint_garbage(context, executor, spin_until):
    clean = [0.0, 0.0, 10.0, 0.0, 20.0, 5.0, 30.0, 5.0]
    planner = PathPlanner(context=context, parameter_overrides=[
        Parameter('path.type', value='waypoints'), Parameter('path.waypoints', value=clean)])
    received = []
    listener = Node('waypoint_listener', context=context)
    listener.create_subscription(Path, 'reference_path', received.append, LATCHED_QOS)
    executor.add_node(planner)
    executor.add_node(listener)
    try:
        assert spin_until(lambda: received)
        length = planner.path.length
        # Empty (an empty list has no element type: refused as the wrong type), one point, one
        # distinct point: refused, the last path stays published.
        for bad in ([], [5.0, 5.0], [5.0, 5.0, 5.0, 5.0, 5.0, 5.0], [0.0, 0.0, 1.0]):
            result = planner.set_parameters([Parameter('path.waypoints', value=bad)])[0]
            assert not result.successful and result.reason, bad
        assert planner.published == 1 and planner.path.length == length
        # Repeated waypoints are dropped: the same path as without them.
        doubled = clean[:4] + clean[2:4] + clean[4:] + clean[-2:]
        assert planner.set_parameters([Parameter('path.waypoints', value=doubled)])[0].successful
        assert spin_until(lambda: len(received) == 2)
        assert planner.path.length == pytest.approx(length, abs=1e-9)
        assert len(received[1].poses) == len(received[0].poses)
        assert not non_finite(received[1])
    finally:
        for node in (listener, planner):
            executor.remove_node(node)
            node.destroy_node()
