"""In-process tests of the switching_mpc node: command, mode, watchdog, rejects, parameters."""

import math

from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.nodes.common import LATCHED_QOS, LATEST_QOS, ParameterError, sensor_qos
from lhd_smpc.nodes.conversions import (fill_pose, msg_to_path, path_to_msg,
                                        seconds_to_stamp, slip_estimate_msg)
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, UInt8


class Driver:
    """Publish synthetic inputs of the node and collect its outputs."""

    def __init__(self, context, executor, spacing=0.2):
        self.spacing = spacing  # of the tracking_reference poses' stamps [s]
        self.node = Node('switching_mpc_driver', context=context)
        node = self.node
        self.error_pub = node.create_publisher(Vector3Stamped, 'tracking_error', LATEST_QOS)
        self.reference_pub = node.create_publisher(Path, 'tracking_reference', LATEST_QOS)
        self.slip_pub = node.create_publisher(TwistWithCovarianceStamped, 'slip_estimate',
                                              LATEST_QOS)
        self.joint_pub = node.create_publisher(JointState, 'joint_states',
                                               sensor_qos('reliable'))
        self.odom_pub = node.create_publisher(Odometry, 'odom', sensor_qos('reliable'))
        # The slip EKF's pose (pose_source: filtered, the default), for pure pursuit.
        self.filtered_pub = node.create_publisher(Odometry, 'odometry/filtered',
                                                  sensor_qos('reliable'))
        self.commands, self.modes, self.paths, self.stamped = [], [], [], []
        node.create_subscription(Float64, 'cmd_articulation_rate',
                                 lambda m: self.commands.append(m.data), LATEST_QOS)
        node.create_subscription(JointState, 'cmd_articulation', self.stamped.append,
                                 LATEST_QOS)
        node.create_subscription(UInt8, 'switching_mode', lambda m: self.modes.append(m.data),
                                 LATEST_QOS)
        node.create_subscription(Path, 'predicted_path', self.paths.append, LATEST_QOS)
        executor.add_node(node)

    def publish(self, t, errors=(0.1, 0.0, 0.0), gamma=0.0, slip=(0.01, 0.01), x=0.0,
                y=0.1, poses=11, filtered_y=None):
        """
        Publish one complete input set at stamp ``t`` for a straight path along x.

        The odometry is at ``(x, y)``, the filtered pose at ``(x, filtered_y)`` (``y`` if None).
        """
        stamp = seconds_to_stamp(t)
        joint = JointState(name=['articulation_joint'], position=[gamma])
        joint.header.stamp = stamp
        self.joint_pub.publish(joint)
        for publisher, lateral in ((self.odom_pub, y),
                                   (self.filtered_pub, y if filtered_y is None else filtered_y)):
            odom = Odometry()
            odom.header.stamp = stamp
            odom.header.frame_id = 'odom'
            fill_pose(odom.pose.pose, x, lateral, 0.0)
            odom.twist.twist.linear.x = 2.0
            publisher.publish(odom)
        if slip is not None:
            beta, alpha = slip
            self.slip_pub.publish(slip_estimate_msg(beta, alpha, None, stamp, 'base_link'))
        xy = np.column_stack((x + 0.4 * np.arange(poses), np.zeros(poses)))
        self.reference_pub.publish(path_to_msg(xy, np.zeros(poses), 'odom', stamp,
                                               spacing=self.spacing))
        error = Vector3Stamped()
        error.header.stamp = stamp
        error.header.frame_id = 'odom'
        error.vector.x, error.vector.y, error.vector.z = errors
        self.error_pub.publish(error)

    def destroy(self, executor):
        executor.remove_node(self.node)
        self.node.destroy_node()


def _start(context, executor, **overrides):
    params = [Parameter(name, value=value) for name, value in overrides.items()]
    node = SwitchingMpc(context=context, parameter_overrides=params)
    executor.add_node(node)
    return node


def _stop(executor, *nodes):
    for node in nodes:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()


def test_input_trigger_answers_each_stamp_once_with_command_mode_and_path(context, executor,
                                                                          spin_until):
    node = _start(context, executor, trigger='input', dwell_time=0.0, sync_tolerance=0.0)
    driver = Driver(context, executor)
    try:
        driver.publish(1.0)
        assert spin_until(lambda: driver.commands and driver.modes and driver.paths)
        u = driver.commands[0]
        assert math.isfinite(u) and u < -0.01, f'left of the path must steer right, got {u}'
        assert driver.modes[0] == 1
        xy, _ = msg_to_path(driver.paths[0])
        assert driver.paths[0].header.frame_id == 'odom' and len(xy) == 11
        np.testing.assert_allclose(xy[0], [0.0, 0.1], atol=1e-12)
        assert abs(xy[-1, 1]) < 0.1, 'the prediction approaches the path'
        # The same stamp again: answered once; the same command is sent again, not solved again.
        driver.publish(1.0)
        assert spin_until(lambda: len(driver.commands) == 2)
        assert driver.commands[1] == u and node.commands == 1 and node.resent == 1
        # Slip 0.06 selects mode 3.
        driver.publish(1.2, slip=(0.06, 0.06))
        assert spin_until(lambda: len(driver.modes) >= 2)
        assert driver.modes[-1] == 3 and node.diagnostics.values['mode'] == 3
        assert node.diagnostics.values['solver_status'] == 'solved'
        assert node.diagnostics.level == 'OK'
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_input_trigger_answers_the_control_instants_only(context, executor, spin_until):
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver = Driver(context, executor)
    try:
        driver.publish(1.0)
        assert spin_until(lambda: driver.commands)
        # Faster odometry: the measurements between two control instants are not answered.
        for count, stamp in enumerate((1.05, 1.1, 1.15), start=1):
            driver.publish(stamp)
            assert spin_until(lambda: node.skipped == count), stamp
        assert len(driver.commands) == 1
        driver.publish(1.2)
        assert spin_until(lambda: len(driver.commands) == 2)
        driver.publish(1.25)
        assert spin_until(lambda: node.skipped == 4)
        driver.publish(1.4)
        assert spin_until(lambda: len(driver.commands) == 3)
        assert spin_until(lambda: node.diagnostics.values.get('skipped_stamps') == 4)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_repeated_state_gets_the_same_stamped_command_again(context, executor, spin_until):
    # The lockstep simulator re-publishes a state nobody answered (its command was lost, or
    # the simulator restarted): tracking_error sends its answer again, and so does the MPC.
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver = Driver(context, executor)
    try:
        driver.publish(1.0)
        assert spin_until(lambda: driver.commands and driver.stamped)
        first = driver.stamped[-1]
        assert first.header.stamp == seconds_to_stamp(1.0)
        assert list(first.name) == ['articulation_joint'] and len(first.position) == 0
        assert first.velocity[0] == driver.commands[-1]
        driver.publish(1.0)
        assert spin_until(lambda: len(driver.stamped) == 2)
        assert driver.stamped[-1] == first and node.resent == 1
        assert node.last_result is not None and node.commands == 1  # not solved again
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_skipped_state_the_simulator_waits_on_is_answered_and_the_periods_named(
        context, executor, spin_until):
    # The simulator's control period (0.1 s) shorter than the MPC's (0.2 s): the state the MPC
    # skipped comes again (the simulator waits on it), and is answered instead of stalling.
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver = Driver(context, executor)
    try:
        driver.publish(1.0)
        assert spin_until(lambda: driver.commands)
        driver.publish(1.1)
        assert spin_until(lambda: node.skipped == 1)
        driver.publish(1.1)
        assert spin_until(lambda: len(driver.commands) == 2 and len(driver.stamped) == 2)
        assert node.period_mismatches == 1 and math.isfinite(driver.commands[-1])
        assert driver.stamped[-1].header.stamp == seconds_to_stamp(1.1)
        # Answered with the controller (its inputs were there), not with 0.0.
        assert driver.commands[-1] != 0.0
        assert spin_until(lambda: node.diagnostics.level == 'WARN'
                          and 'control_period = 0.2 s' in node.diagnostics.message)
        driver.publish(1.3)
        assert spin_until(lambda: len(driver.commands) == 3)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_wait_for_slip_holds_the_step_until_the_slip_of_that_stamp(context, executor,
                                                                   spin_until):
    node = _start(context, executor, trigger='input', wait_for_slip=True, sync_tolerance=0.0)
    driver = Driver(context, executor)
    try:
        driver.publish(2.0, slip=None)
        assert not spin_until(lambda: driver.commands, 0.3)
        driver.slip_pub.publish(slip_estimate_msg(0.03, 0.03, None, seconds_to_stamp(2.0),
                                                  'base_link'))
        assert spin_until(lambda: driver.commands and driver.modes)
        assert driver.modes[-1] == 2
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_preview_spaced_by_another_period_is_refused_naming_both(context, executor,
                                                                   spin_until):
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver = Driver(context, executor, spacing=0.1)  # tracking_error with T_s 0.1 s
    try:
        driver.publish(1.0)
        assert spin_until(lambda: node.diagnostics.rejected['tracking_reference'] == 1)
        reason = node.diagnostics.reasons['tracking_reference']
        assert '0.1 s apart' in reason and 'control_period is 0.2 s' in reason, reason
        assert spin_until(lambda: node.diagnostics.level == 'ERROR')
        assert 'control_period is 0.2 s' in node.diagnostics.message
        assert not spin_until(lambda: driver.commands, 0.3)
        driver.spacing = 0.2
        driver.publish(1.2)
        assert spin_until(lambda: driver.commands)
        assert node.diagnostics.level != 'ERROR'
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_nan_input_is_rejected_and_counted_nothing_published(context, executor, spin_until):
    node = _start(context, executor, trigger='input')
    driver = Driver(context, executor)
    try:
        driver.publish(1.0, errors=(math.nan, 0.0, 0.0))
        assert spin_until(lambda: node.diagnostics.rejected['tracking_error'] == 1)
        assert 'non-finite' in node.diagnostics.reasons['tracking_error']
        driver.publish(1.2, gamma=math.inf)
        assert spin_until(lambda: node.diagnostics.rejected['joint_states'] == 1)
        driver.publish(1.4, poses=5)
        assert spin_until(lambda: node.diagnostics.rejected['tracking_reference'] == 1)
        assert 'N_p + 1 = 11' in node.diagnostics.reasons['tracking_reference']
        assert not driver.commands
        driver.publish(1.6)
        assert spin_until(lambda: driver.commands)
        assert all(math.isfinite(u) for u in driver.commands)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_timer_watchdog_commands_zero_on_stale_input_and_recovers(context, executor,
                                                                  spin_until):
    # The timeouts leave a busy machine's executor 1.5 s between a message and the next step.
    node = _start(context, executor, trigger='timer', control_period=0.05, input_timeout=1.5,
                  slip_timeout=1.5, dwell_time=0.0)
    driver = Driver(context, executor, spacing=0.05)
    try:
        driver.publish(1.0, slip=None)
        assert spin_until(lambda: driver.modes and driver.commands
                          and driver.commands[-1] < -0.01)
        # No slip estimate yet: zero slip, mode 1, WARN.
        assert driver.modes[-1] == 1 and node.diagnostics.level == 'WARN'
        assert 'no slip estimate' in node.diagnostics.message
        # Silence: after input_timeout the command is 0.0 and the status ERROR.
        assert spin_until(lambda: driver.commands[-1] == 0.0 and node.stale, 6.0)
        assert spin_until(lambda: node.diagnostics.level == 'ERROR')
        assert 'tracking_error' in node.diagnostics.message
        # Fresh data (now with a slip estimate): the loop runs again by itself.
        count = len(driver.commands)
        driver.publish(2.0, slip=(0.05, 0.05))
        assert spin_until(lambda: len(driver.commands) > count and driver.commands[-1] < -0.01
                          and driver.modes[-1] == 3)
        assert spin_until(lambda: node.diagnostics.level == 'OK')
    finally:
        driver.destroy(executor)
        _stop(executor, node)


@pytest.mark.parametrize('name, value', [
    ('control_horizon', 11), ('control_period', 0.0), ('r_weight', -1.0),
    ('slip_set_bounds', [0.04, 0.02, 0.09]), ('mode_beta', [0.01, 0.02]),
])
def test_bad_parameters_refuse_to_start(context, name, value):
    with pytest.raises(ParameterError, match=name):
        SwitchingMpc(context=context, parameter_overrides=[Parameter(name, value=value)])


def test_live_parameter_changes_are_validated_and_take_effect(context, executor, spin_until):
    node = _start(context, executor, trigger='input')
    driver = Driver(context, executor)
    try:
        for name, value, reason in (('control_horizon', 20, 'control_horizon'),
                                    ('slip_set_bounds', [0.05, 0.04, 0.09], 'increasing'),
                                    ('q_weights', [1.0, -1.0, 1.0], 'q_weights'),
                                    ('control_period', -0.2, 'control_period'),
                                    ('model', 'linear', 'model')):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and reason in result.reason, result.reason
        assert node.controller.mpc_settings.control_horizon == 5
        driver.publish(1.0)
        assert spin_until(lambda: driver.commands)
        before = driver.commands[-1]
        result = node.set_parameters([Parameter('model', value='paper'),
                                      Parameter('prediction_horizon', value=8)])
        assert all(r.successful for r in result)
        assert node.controller.mpc_settings.model == 'paper'
        assert node.controller.u_prev == pytest.approx(before)     # carried over
        driver.publish(1.2)
        assert spin_until(lambda: len(driver.commands) >= 2 and len(driver.paths) >= 2)
        assert len(driver.paths[-1].poses) == 9
        assert driver.commands[-1] != pytest.approx(before, abs=1e-9)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_the_qps_of_speed_range_are_set_up_when_the_node_configures(context):
    default = SwitchingMpc(context=context)
    try:  # by default standstill only, besides the nominal speed
        assert all(sorted(mpc._builds) == [0.0, 2.0] for mpc in default.controller.controllers)
    finally:
        default.destroy_node()
    node = SwitchingMpc(context=context,
                        parameter_overrides=[Parameter('speed_range', value=[-3.0, 3.0])])
    try:
        for mpc in node.controller.controllers:  # -3 ... 3 m/s every 0.1 m/s
            assert len(mpc._builds) == 61 and mpc.speed == 2.0
        result = node.set_parameters([Parameter('speed_range', value=[0.0, 1.0])])[0]
        assert result.successful
        assert all(len(mpc._builds) == 12 for mpc in node.controller.controllers)
        result = node.set_parameters([Parameter('speed_range', value=[-20.0, 20.0])])[0]
        assert not result.successful and 'speed_range' in result.reason, result.reason
        assert node.controller.mpc_settings.speed_range == (0.0, 1.0)
    finally:
        node.destroy_node()


def test_pure_pursuit_controller_steers_back_to_the_path(context, executor, spin_until):
    node = _start(context, executor, trigger='input', controller='pure_pursuit')
    driver = Driver(context, executor)
    try:
        driver.publish(1.0, y=0.5)
        assert spin_until(lambda: driver.commands)
        assert driver.commands[-1] < -0.1 and node.diagnostics.values['controller'] == \
            'pure_pursuit'
    finally:
        driver.destroy(executor)
        _stop(executor, node)


@pytest.mark.parametrize('pose_source, steer', [('filtered', 1.0), ('raw', -1.0)])
def test_pure_pursuit_steers_from_the_pose_of_pose_source(context, executor, spin_until,
                                                          pose_source, steer):
    # The odometry 0.5 m left of the path, the filtered pose (a rejected fix) 0.5 m right.
    overrides = {} if pose_source == 'filtered' else {'pose_source': pose_source}
    node = _start(context, executor, trigger='input', controller='pure_pursuit', **overrides)
    driver = Driver(context, executor)
    try:
        assert node.pose_topic == {'filtered': 'odometry/filtered', 'raw': 'odom'}[pose_source]
        driver.publish(1.0, y=0.5, filtered_y=-0.5)
        assert spin_until(lambda: driver.commands)
        assert steer * driver.commands[-1] > 0.1, (pose_source, driver.commands[-1])
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_goal_reached_commands_zero_until_it_is_false_again(context, executor, spin_until):
    node = _start(context, executor, trigger='input', dwell_time=0.0, sync_tolerance=0.0)
    driver = Driver(context, executor)
    goal = driver.node.create_publisher(Bool, 'goal_reached', LATCHED_QOS)
    try:
        driver.publish(1.0)
        assert spin_until(lambda: driver.commands)
        assert driver.commands[-1] < -0.01
        goal.publish(Bool(data=True))
        assert spin_until(lambda: node.goal_reached)
        driver.publish(1.2)
        assert spin_until(lambda: len(driver.commands) == 2)
        assert driver.commands[-1] == 0.0
        assert node.diagnostics.level == 'OK'
        assert node.diagnostics.message == 'goal reached: commanding 0.0'
        assert node.diagnostics.values['goal_reached'] is True
        goal.publish(Bool(data=False))
        assert spin_until(lambda: not node.goal_reached)
        driver.publish(1.4)
        assert spin_until(lambda: len(driver.commands) == 3)
        assert driver.commands[-1] < -0.01
    finally:
        driver.destroy(executor)
        _stop(executor, node)
