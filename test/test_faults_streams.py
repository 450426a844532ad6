"""
Faults, stopped streams: every input of every consumer stops, and comes back.

Real time (the timer and event triggers), where timeouts apply: a driver node publishes the
inputs on a timer, stamped with its clock, and stops one stream. The consumer must notice within
its timeout (and keep working while the stream flows: the commands before the first zero steer),
command gamma_dot = 0 (switching_mpc) or hold it (kinematic_sim), report ERROR naming the
stream, and recover by itself when the stream returns. In lockstep time only advances with
commands: a silent controller freezes the simulated vehicle, which re-publishes the same state.
The reference path is latched: its publisher going away leaves the last path in force.

The lower bound (nothing before the timeout) holds by construction (age > timeout) and is not
asserted against the test's clock: one executor runs the driver and the node, and under CPU load
a stall of the executor makes the node miss messages the driver did send, which is a real
silence for the node.
"""

from geometry_msgs.msg import Vector3Stamped
from lhd_smpc.nodes.conversions import (articulation_command, fill_pose, path_to_msg,
                                        seconds_to_stamp, slip_estimate_msg, stamp_to_seconds)
from lhd_smpc.nodes.kinematic_sim import KinematicSim
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.qos import LATCHED_QOS
from lhd_smpc.nodes.slip_estimator import SlipEstimator
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from lhd_smpc.nodes.tracking_error import TrackingError
from lhd_smpc.vehicle import GAMMA
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from topic_driver import TOPICS

RATE = 20.0        # [Hz] of every driven stream
TIMEOUT = 0.5      # [s] input_timeout / slip_timeout / command_timeout of the node under test
MARGIN = 5.0       # [s] allowed beyond the timeout for detection and recovery (busy machine)
SPEED = 2.0        # [m/s]
MPC_PERIOD = 0.05  # the MPC's control_period, the tracking_reference pose spacing [s]
JOINT = 'articulation_joint'


def _odom(stamp, t0):
    """Odometry of a vehicle driving along x at SPEED, 0.1 m left of the x axis."""
    msg = Odometry()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = 'odom'
    msg.child_frame_id = 'base_link'
    fill_pose(msg.pose.pose, SPEED * (stamp - t0), 0.1, 0.0)
    msg.twist.twist.linear.x = SPEED
    return msg


def _joints(stamp, t0):
    msg = JointState(name=[JOINT], position=[0.0], velocity=[0.0])
    msg.header.stamp = seconds_to_stamp(stamp)
    return msg


def _slip(stamp, t0):
    return slip_estimate_msg(0.01, 0.01, None, seconds_to_stamp(stamp), 'base_link')


def _error(stamp, t0):
    msg = Vector3Stamped()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = 'odom'
    msg.vector.x = 0.1  # left of the path: the controller steers right (u < 0)
    return msg


def _reference(stamp, t0):
    x = SPEED * (stamp - t0)
    xy = np.column_stack((x + 0.4 * np.arange(11), np.zeros(11)))
    return path_to_msg(xy, np.zeros(11), 'odom', seconds_to_stamp(stamp), spacing=MPC_PERIOD)


def _command(stamp, t0):
    return articulation_command(0.2, seconds_to_stamp(stamp), JOINT)


MAKERS = {'odom': _odom, 'joint_states': _joints, 'slip_estimate': _slip,
          'tracking_error': _error, 'tracking_reference': _reference,
          'cmd_articulation': _command}


class Streamer:
    """
    A driver node: publishes ``streams`` at RATE, stamped with its clock; records outputs.

    ``stop(topic)`` / ``resume(topic)`` switch one stream; ``received[topic]`` holds
    ``(driver clock time [s], message)`` of every output it listens to.
    """

    def __init__(self, context, executor, streams, outputs):
        self.node = Node('stream_driver', context=context)
        self.streams = list(streams)
        self.enabled = set(streams)
        self.pub = {topic: self.node.create_publisher(TOPICS[topic][0], topic, TOPICS[topic][1])
                    for topic in streams}
        self.makers = dict(MAKERS)  # topic -> (driver time, t0) -> message
        self.last_sent = {}
        self.sent = dict.fromkeys(streams, 0)
        self.received = {}
        for topic in outputs:
            self.received[topic] = []
            kind, qos = TOPICS[topic]
            self.node.create_subscription(kind, topic, self._recorder(topic), qos)
        self.t0 = self.now()
        self.node.create_timer(1.0 / RATE, self._tick)
        executor.add_node(self.node)
        self.executor = executor

    def now(self):
        """Return the driver's clock [s] (the system clock, as the nodes under test use)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _recorder(self, topic):
        def record(msg):
            self.received[topic].append((self.now(), msg))
        return record

    def _tick(self):
        now = self.now()
        for topic in self.streams:
            if topic in self.enabled:
                self.pub[topic].publish(self.makers[topic](now, self.t0))
                self.last_sent[topic] = now
                self.sent[topic] += 1

    def stop(self, topic):
        """Stop publishing ``topic``; return the time of its last message [s]."""
        self.enabled.discard(topic)
        return self.last_sent.get(topic, self.now())

    def resume(self, topic):
        """Publish ``topic`` again from the next tick on."""
        self.enabled.add(topic)

    def since(self, topic, time):
        """Return the messages of ``topic`` received after ``time`` [s] as (time, msg)."""
        return [(t, m) for t, m in self.received[topic] if t > time]

    def destroy(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def _destroy(executor, *nodes):
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()


# ---------------------------------------------------------------------------- switching_mpc
MPC_STREAMS = ('slip_estimate', 'joint_states', 'odom', 'tracking_reference', 'tracking_error')


@pytest.mark.parametrize('trigger', ['timer', 'event'])
@pytest.mark.parametrize('stream', MPC_STREAMS)
def test_switching_mpc_commands_zero_while_a_stream_is_stopped_and_recovers(
        context, executor, spin_until, stream, trigger):
    node = SwitchingMpc(context=context, parameter_overrides=[
        Parameter('trigger', value=trigger), Parameter('control_period', value=MPC_PERIOD),
        Parameter('input_timeout', value=TIMEOUT), Parameter('slip_timeout', value=TIMEOUT),
        Parameter('dwell_time', value=0.0)])
    executor.add_node(node)
    driver = Streamer(context, executor, MPC_STREAMS,
                      ['cmd_articulation_rate'])
    commands = driver.received['cmd_articulation_rate']
    try:
        assert spin_until(lambda: commands and commands[-1][1].data < -0.01
                          and node.diagnostics.level != 'ERROR' and not node.stale)
        last = driver.stop(stream)

        def zero_and_error():
            # The node took the stream's last message (its stamp is the time it was sent) and
            # then saw nothing for the timeout: it stays stale now, whatever the executor does.
            return (node.latest[stream][0] == pytest.approx(last, abs=1e-6)
                    and node.stale == [stream] and node.diagnostics.level == 'ERROR'
                    and stream in node.diagnostics.message and commands[-1][1].data == 0.0)
        assert spin_until(zero_and_error, TIMEOUT + MARGIN), node.diagnostics.message
        assert driver.now() - last > TIMEOUT
        # Still stopped: every command is 0.0.
        held = len(commands)
        assert spin_until(lambda: len(commands) >= held + 3)
        assert all(m.data == 0.0 for _, m in commands[held:])
        # The stream returns: the loop steers again by itself, the ERROR clears.
        back = driver.now()
        driver.resume(stream)
        assert spin_until(lambda: any(m.data < -0.01 for _, m in driver.since(
            'cmd_articulation_rate', back)) and node.diagnostics.level != 'ERROR', MARGIN), \
            node.diagnostics.message
    finally:
        driver.destroy()
        _destroy(executor, node)


# ---------------------------------------------------------------------------- tracking_error
@pytest.fixture
def tracking(context, executor, spin_until):
    """Give a real-time tracking_error on a straight path, its inputs streamed."""
    node = TrackingError(context=context, parameter_overrides=[
        Parameter('input_timeout', value=TIMEOUT), Parameter('slip_timeout', value=TIMEOUT),
        Parameter('pose_source', value='raw')])
    executor.add_node(node)
    driver = Streamer(context, executor, ('slip_estimate', 'joint_states', 'odom'),
                      ['tracking_error'])
    path_pub = driver.node.create_publisher(Path, 'reference_path', LATCHED_QOS)
    xy = np.column_stack((np.linspace(-10.0, 200.0, 2101), np.zeros(2101)))
    path_pub.publish(path_to_msg(xy, np.zeros(len(xy)), 'odom', seconds_to_stamp(0.0)))
    try:
        assert spin_until(lambda: driver.received['tracking_error']
                          and node.diagnostics.level == 'OK')
        yield node, driver
    finally:
        driver.destroy()
        _destroy(executor, node)


@pytest.mark.parametrize('stream', ['odom', 'joint_states'])
def test_tracking_error_reports_a_stopped_pose_stream_and_recovers(tracking, spin_until,
                                                                   stream):
    node, driver = tracking
    last = driver.stop(stream)
    assert spin_until(lambda: node._last_stamp[stream] == pytest.approx(last, abs=1e-6)
                      and node.diagnostics.level == 'ERROR'
                      and node.diagnostics.message.startswith(stream), TIMEOUT + MARGIN)
    assert driver.now() - last > TIMEOUT
    # Nothing is published for an incomplete set (within sync_tolerance one more odom may
    # still pair with the last joint_states).
    quiet = driver.now()
    assert spin_until(lambda: driver.now() > quiet + 0.2)
    assert not [m for _, m in driver.received['tracking_error']
                if stamp_to_seconds(m.header.stamp) > last + 0.06]
    back = driver.now()
    driver.resume(stream)
    assert spin_until(lambda: driver.since('tracking_error', back)
                      and node.diagnostics.level == 'OK', MARGIN), node.diagnostics.message


def test_tracking_error_reports_a_stopped_slip_estimate_and_recovers(tracking, spin_until):
    node, driver = tracking
    last = driver.stop('slip_estimate')
    assert spin_until(lambda: node.diagnostics.level == 'ERROR'
                      and 'slip_estimate' in node.diagnostics.message, TIMEOUT + MARGIN)
    # The lag is measured in stamps: the last estimate's stamp against the newest odometry.
    assert node._last_stamp['odom'] - node._slip[0] > TIMEOUT
    assert driver.now() - last > TIMEOUT
    # The errors are still published (the last estimate is used; the MPC stops on its own
    # slip timeout).
    quiet = driver.now()
    assert spin_until(lambda: len(driver.since('tracking_error', quiet)) >= 3)
    driver.resume('slip_estimate')
    assert spin_until(lambda: node.diagnostics.level == 'OK', MARGIN), node.diagnostics.message


def test_the_latched_path_stays_in_force_when_the_planner_stops(context, executor,
                                                                spin_until):
    planner = PathPlanner(context=context, parameter_overrides=[
        Parameter('path.type', value='line'), Parameter('path.start', value=[-10.0, 0.0]),
        Parameter('path.end', value=[200.0, 0.0])])
    node = TrackingError(context=context, parameter_overrides=[
        Parameter('input_timeout', value=TIMEOUT), Parameter('slip_timeout', value=TIMEOUT),
        Parameter('pose_source', value='raw')])
    executor.add_node(planner)
    executor.add_node(node)
    driver = Streamer(context, executor, ('slip_estimate', 'joint_states', 'odom'),
                      ['tracking_error'])
    try:
        assert spin_until(lambda: driver.received['tracking_error']
                          and node.diagnostics.level == 'OK')
        path = node.path
        _destroy(executor, planner)
        planner = None
        gone = driver.now()
        assert spin_until(lambda: driver.now() > gone + TIMEOUT + 0.3)
        assert node.path is path and node.diagnostics.level == 'OK'
        errors = driver.since('tracking_error', gone)
        assert len(errors) > 5
        assert errors[-1][1].vector.x == pytest.approx(0.1, abs=1e-9)
    finally:
        driver.destroy()
        _destroy(executor, node, *([planner] if planner is not None else []))


# ---------------------------------------------------------------------------- slip_estimator
@pytest.mark.parametrize('stream', ['odom', 'joint_states'])
def test_slip_estimator_reports_a_stopped_stream_and_recovers(context, executor, spin_until,
                                                              stream):
    node = SlipEstimator(context=context, parameter_overrides=[
        Parameter('input_timeout', value=TIMEOUT)])
    executor.add_node(node)
    driver = Streamer(context, executor, ('joint_states', 'odom'),
                      ['slip_estimate'])
    try:
        assert spin_until(lambda: len(driver.received['slip_estimate']) > 3
                          and node.diagnostics.level != 'ERROR')
        last = driver.stop(stream)
        assert spin_until(lambda: node._last_stamp[stream] == pytest.approx(last, abs=1e-6)
                          and node.diagnostics.level == 'ERROR'
                          and node.diagnostics.message.startswith(stream), TIMEOUT + MARGIN)
        assert driver.now() - last > TIMEOUT
        assert node.stale == [stream]
        # No estimate without both measurements (estimates carry the measurement stamp; within
        # sync_tolerance one more odom may still pair with the last joint_states).
        assert not [m for _, m in driver.received['slip_estimate']
                    if stamp_to_seconds(m.header.stamp) > last + 0.06]
        back = driver.now()
        driver.resume(stream)
        assert spin_until(lambda: len(driver.since('slip_estimate', back)) > 2
                          and node.diagnostics.level != 'ERROR', MARGIN), \
            node.diagnostics.message
        assert node.diagnostics.rejected['gate'] == 0
    finally:
        driver.destroy()
        _destroy(executor, node)


# ---------------------------------------------------------------------------- kinematic_sim
def test_kinematic_sim_holds_the_articulation_while_commands_stop_and_recovers(
        context, executor, spin_until):
    node = KinematicSim(context=context, parameter_overrides=[
        Parameter('mode', value='realtime'), Parameter('publish_rate', value=RATE),
        Parameter('command_timeout', value=TIMEOUT), Parameter('slip.type', value='constant'),
        Parameter('slip.beta', value=[0.0])])
    executor.add_node(node)
    driver = Streamer(context, executor, ('cmd_articulation',),
                      ['joint_states'])
    joints = driver.received['joint_states']
    try:
        driver.stop('cmd_articulation')  # nothing yet: waiting, gamma_dot = 0, WARN
        assert spin_until(lambda: node.watchdog, TIMEOUT + MARGIN)
        assert node.diagnostics.level == 'WARN' and 'no command yet' in node.diagnostics.message
        assert joints and all(m.velocity[0] == 0.0 for _, m in joints)
        driver.resume('cmd_articulation')
        assert spin_until(lambda: joints and joints[-1][1].velocity[0] == pytest.approx(0.2)
                          and node.diagnostics.level == 'OK')
        last = driver.stop('cmd_articulation')
        assert spin_until(lambda: node.commands == driver.sent['cmd_articulation']
                          and node.diagnostics.level == 'ERROR'
                          and joints[-1][1].velocity[0] == 0.0, TIMEOUT + MARGIN)
        assert driver.now() - last > TIMEOUT
        assert 'no command' in node.diagnostics.message
        gamma = node.sim.state[GAMMA]
        held = len(joints)
        assert spin_until(lambda: len(joints) > held + 5)
        assert node.sim.state[GAMMA] == gamma
        assert all(m.velocity[0] == 0.0 and m.position[0] == gamma for _, m in joints[held:])
        driver.resume('cmd_articulation')
        assert spin_until(lambda: joints[-1][1].velocity[0] == pytest.approx(0.2)
                          and node.diagnostics.level == 'OK', MARGIN)
    finally:
        driver.destroy()
        _destroy(executor, node)


def test_lockstep_simulator_freezes_while_no_command_comes(context, executor, spin_until):
    node = KinematicSim(context=context, parameter_overrides=[
        Parameter('start_time', value=5.0), Parameter('resend_period', value=0.05)])
    executor.add_node(node)
    driver = Streamer(context, executor, ('cmd_articulation',),
                      ['odom'])
    odom = driver.received['odom']
    # Lockstep pairs a command with its state by stamp: each answers the newest state.
    driver.makers['cmd_articulation'] = lambda now, t0: articulation_command(
        0.2, odom[-1][1].header.stamp if odom else seconds_to_stamp(5.0), JOINT)
    try:
        assert spin_until(lambda: any(stamp_to_seconds(m.header.stamp) > 5.3 for _, m in odom))
        last = driver.stop('cmd_articulation')
        assert spin_until(lambda: len(driver.since('odom', last + 0.1)) >= 3)
        state, steps = node.sim.state, node.steps
        resent = driver.since('odom', last + 0.1)
        assert len({stamp_to_seconds(m.header.stamp) for _, m in resent}) == 1
        assert len({m.pose.pose.position.x for _, m in resent}) == 1
        np.testing.assert_array_equal(node.sim.state, state)
        assert node.steps == steps
        driver.resume('cmd_articulation')
        assert spin_until(lambda: node.steps > steps + 2)
    finally:
        driver.destroy()
        _destroy(executor, node)
