"""In-process tests of the switching_mpc node: command, mode, watchdog, rejects, parameters."""

import math
import time

from lhd_smpc.identification import ActuatorEstimate
from lhd_smpc.nodes import switching_mpc
from lhd_smpc.nodes.conversions import msg_to_path, seconds_to_stamp, stamp_to_seconds
from lhd_smpc.nodes.parameters import ParameterError
from lhd_smpc.nodes.qos import LATCHED_QOS
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Bool
from topic_driver import Driver

INPUTS = ('tracking_error', 'tracking_reference', 'slip_estimate', 'joint_states', 'odom',
          'odometry/filtered')
OUTPUTS = ('cmd_articulation_rate', 'cmd_articulation', 'switching_mode', 'predicted_path')


def _driver(context, executor, spacing=0.2):
    """
    Return a driver of the node's inputs, and its records of the outputs.

    :param spacing: between the stamps of the tracking_reference poses [s]
    :return: ``driver, (commands, stamped commands, modes, predicted paths)``
    """
    driver = Driver(context, executor, INPUTS, OUTPUTS, 'switching_mpc_driver',
                    reference_spacing=spacing)
    return driver, tuple(driver.received[topic] for topic in OUTPUTS)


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
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands and modes and paths)
        u = commands[0]
        assert math.isfinite(u) and u < -0.01, f'left of the path must steer right, got {u}'
        assert modes[0] == 1
        xy, _ = msg_to_path(paths[0])
        assert paths[0].header.frame_id == 'odom' and len(xy) == 11
        np.testing.assert_allclose(xy[0], [0.0, 0.1], atol=1e-12)
        assert abs(xy[-1, 1]) < 0.1, 'the prediction approaches the path'
        # The same stamp again: answered once; the same command is sent again, not solved again.
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: len(commands) == 2)
        assert commands[1] == u and node.commands == 1 and node.resent == 1
        # Slip 0.06 selects mode 3.
        driver.send_mpc_inputs(1.2, slip=(0.06, 0.06))
        assert spin_until(lambda: len(modes) >= 2)
        assert modes[-1] == 3 and node.diagnostics.values['mode'] == 3
        assert node.diagnostics.values['solver_status'] == 'solved'
        assert node.diagnostics.level == 'OK'
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_input_trigger_answers_the_control_instants_only(context, executor, spin_until):
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands)
        # Faster odometry: the measurements between two control instants are not answered.
        for count, stamp in enumerate((1.05, 1.1, 1.15), start=1):
            driver.send_mpc_inputs(stamp)
            assert spin_until(lambda: node.instants.skipped == count), stamp
        assert len(commands) == 1
        driver.send_mpc_inputs(1.2)
        assert spin_until(lambda: len(commands) == 2)
        driver.send_mpc_inputs(1.25)
        assert spin_until(lambda: node.instants.skipped == 4)
        driver.send_mpc_inputs(1.4)
        assert spin_until(lambda: len(commands) == 3)
        assert spin_until(lambda: node.diagnostics.values.get('skipped_stamps') == 4)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_repeated_state_gets_the_same_stamped_command_again(context, executor, spin_until):
    # The lockstep simulator re-publishes a state nobody answered (its command was lost, or
    # the simulator restarted): tracking_error sends its answer again, and so does the MPC.
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands and stamped)
        first = stamped[-1]
        assert first.header.stamp == seconds_to_stamp(1.0)
        assert list(first.name) == ['articulation_joint'] and len(first.position) == 0
        assert first.velocity[0] == commands[-1]
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: len(stamped) == 2)
        assert stamped[-1] == first and node.resent == 1
        assert node.last_result is not None and node.commands == 1  # not solved again
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_tracking_error_of_an_answered_stamp_is_answered_again_only_as_a_lockstep_repeat(
        context, executor, spin_until):
    # Real time (sync_tolerance 0.05): no one re-publishes a state, so a tracking_error of the
    # stamp answered, or of one skipped, comes from a second source (another chain in the DDS
    # domain): dropped and counted, neither re-sent nor answered as a period mismatch. In
    # lockstep (0) only the same errors are the state again.
    for tolerance, resent in ((0.05, 0), (0.0, 1)):
        node = _start(context, executor, trigger='input', sync_tolerance=tolerance,
                      control_period=0.2)
        driver, (commands, stamped, modes, paths) = _driver(context, executor)
        try:
            driver.send_mpc_inputs(1.0)
            assert spin_until(lambda: len(stamped) == 1)
            driver.send_error(1.0, (0.1, 0.0, 0.0))     # the same errors again
            assert spin_until(lambda: node.resent + node.diagnostics.rejected[
                'repeated_stamp'] == 1)
            driver.send_error(1.0, (0.3, 0.0, 0.0))     # other errors of the answered stamp
            assert spin_until(lambda: node.diagnostics.rejected['repeated_stamp'] == 2 - resent)
            driver.send_mpc_inputs(1.1)                  # skipped: between control instants
            assert spin_until(lambda: node.instants.skipped == 1)
            driver.send_error(1.1, (0.2, 0.0, 0.0))
            assert spin_until(lambda: node.diagnostics.rejected['repeated_stamp'] == 3 - resent)
            driver.send_mpc_inputs(1.2)
            assert spin_until(lambda: len(stamped) == 2 + resent)
            expected = [1.0] * (1 + resent) + [1.2]
            assert [m.header.stamp for m in stamped] == [seconds_to_stamp(t) for t in expected]
            assert node.resent == resent and node.period_mismatches == 0
            assert node.commands == 2
        finally:
            driver.destroy(executor)
            _stop(executor, node)


def test_a_skipped_state_the_simulator_waits_on_is_answered_and_the_periods_named(
        context, executor, spin_until):
    # The simulator's control period (0.1 s) shorter than the MPC's (0.2 s): the state the MPC
    # skipped comes again (the simulator waits on it), and is answered instead of stalling.
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands)
        driver.send_mpc_inputs(1.1)
        assert spin_until(lambda: node.instants.skipped == 1)
        driver.send_mpc_inputs(1.1)
        assert spin_until(lambda: len(commands) == 2 and len(stamped) == 2)
        assert node.period_mismatches == 1 and math.isfinite(commands[-1])
        assert stamped[-1].header.stamp == seconds_to_stamp(1.1)
        # Answered with the controller (its inputs were there), not with 0.0.
        assert commands[-1] != 0.0
        assert spin_until(lambda: node.diagnostics.level == 'WARN'
                          and 'control_period = 0.2 s' in node.diagnostics.message)
        driver.send_mpc_inputs(1.3)
        assert spin_until(lambda: len(commands) == 3)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_wait_for_slip_holds_the_step_until_the_slip_of_that_stamp(context, executor,
                                                                   spin_until):
    node = _start(context, executor, trigger='input', wait_for_slip=True, sync_tolerance=0.0)
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(2.0, slip=None)
        assert not spin_until(lambda: commands, 0.3)
        driver.send_slip(2.0, 0.03, 0.03)
        assert spin_until(lambda: commands and modes)
        assert modes[-1] == 2
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_preview_spaced_by_another_period_is_refused_naming_both(context, executor,
                                                                   spin_until):
    node = _start(context, executor, trigger='input', sync_tolerance=0.0, control_period=0.2)
    # The tracking_reference of a tracking_error with T_s 0.1 s.
    driver, (commands, stamped, modes, paths) = _driver(context, executor, spacing=0.1)
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: node.diagnostics.rejected['tracking_reference'] == 1)
        reason = node.diagnostics.reasons['tracking_reference']
        assert '0.1 s apart' in reason and 'control_period is 0.2 s' in reason, reason
        assert spin_until(lambda: node.diagnostics.level == 'ERROR')
        assert 'control_period is 0.2 s' in node.diagnostics.message
        assert not spin_until(lambda: commands, 0.3)
        driver.reference_spacing = 0.2
        driver.send_mpc_inputs(1.2)
        assert spin_until(lambda: commands)
        assert node.diagnostics.level != 'ERROR'
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_nan_input_is_rejected_and_counted_nothing_published(context, executor, spin_until):
    node = _start(context, executor, trigger='input')
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(1.0, errors=(math.nan, 0.0, 0.0))
        assert spin_until(lambda: node.diagnostics.rejected['tracking_error'] == 1)
        assert 'non-finite' in node.diagnostics.reasons['tracking_error']
        driver.send_mpc_inputs(1.2, gamma=math.inf)
        assert spin_until(lambda: node.diagnostics.rejected['joint_states'] == 1)
        driver.send_mpc_inputs(1.4, poses=5)
        assert spin_until(lambda: node.diagnostics.rejected['tracking_reference'] == 1)
        assert 'N_p + 1 = 11' in node.diagnostics.reasons['tracking_reference']
        assert not commands
        driver.send_mpc_inputs(1.6)
        assert spin_until(lambda: commands)
        assert all(math.isfinite(u) for u in commands)
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_timer_watchdog_commands_zero_on_stale_input_and_recovers(context, executor,
                                                                  spin_until):
    # The timeouts leave a busy machine's executor 1.5 s between a message and the next step.
    node = _start(context, executor, trigger='timer', control_period=0.05, input_timeout=1.5,
                  slip_timeout=1.5, dwell_time=0.0)
    driver, (commands, stamped, modes, paths) = _driver(context, executor, spacing=0.05)
    try:
        driver.send_mpc_inputs(1.0, slip=None)
        assert spin_until(lambda: modes and commands
                          and commands[-1] < -0.01)
        # No slip estimate yet: zero slip, mode 1, WARN.
        assert modes[-1] == 1 and node.diagnostics.level == 'WARN'
        assert 'no slip estimate' in node.diagnostics.message
        # Silence: after input_timeout the command is 0.0 and the status ERROR.
        assert spin_until(lambda: commands[-1] == 0.0 and node.stale, 6.0)
        assert spin_until(lambda: node.diagnostics.level == 'ERROR')
        assert 'tracking_error' in node.diagnostics.message
        # Fresh data (now with a slip estimate): the loop runs again by itself.
        count = len(commands)
        driver.send_mpc_inputs(2.0, slip=(0.05, 0.05))
        assert spin_until(lambda: len(commands) > count and commands[-1] < -0.01
                          and modes[-1] == 3)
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
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        for name, value, reason in (('control_horizon', 20, 'control_horizon'),
                                    ('slip_set_bounds', [0.05, 0.04, 0.09], 'increasing'),
                                    ('q_weights', [1.0, -1.0, 1.0], 'q_weights'),
                                    ('control_period', -0.2, 'control_period'),
                                    ('model', 'linear', 'model')):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and reason in result.reason, result.reason
        assert node.controller.mpc_settings.control_horizon == 5
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands)
        before = commands[-1]
        result = node.set_parameters([Parameter('model', value='paper'),
                                      Parameter('prediction_horizon', value=8)])
        assert all(r.successful for r in result)
        assert node.controller.mpc_settings.model == 'paper'
        assert node.controller.u_prev == pytest.approx(before)     # carried over
        driver.send_mpc_inputs(1.2)
        assert spin_until(lambda: len(commands) >= 2 and len(paths) >= 2)
        assert len(paths[-1].poses) == 9
        assert commands[-1] != pytest.approx(before, abs=1e-9)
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
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    try:
        driver.send_mpc_inputs(1.0, y=0.5)
        assert spin_until(lambda: commands)
        assert commands[-1] < -0.1 and node.diagnostics.values['controller'] == \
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
    driver, (commands, *_) = _driver(context, executor)
    try:
        assert node.pose_topic == {'filtered': 'odometry/filtered', 'raw': 'odom'}[pose_source]
        driver.send_mpc_inputs(1.0, y=0.5, filtered_y=-0.5)
        assert spin_until(lambda: commands)
        assert steer * commands[-1] > 0.1, (pose_source, commands[-1])
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_the_pose_of_pose_source_is_subscribed_to_only_while_pure_pursuit_runs(
        context, executor, spin_until):
    # The MPC gets the pose as the errors: it takes no odometry/filtered of its own, so the
    # slip_estimator need not build it for the MPC; pure pursuit, switched to live, does.
    node = _start(context, executor)
    watcher = Driver(context, executor, (), (), 'pose_source_watcher')
    try:
        def subscribers():
            return watcher.node.count_subscribers('/odometry/filtered')
        assert spin_until(lambda: node.active) and subscribers() == 0
        assert node.set_parameters([Parameter('controller', value='pure_pursuit')])[0].successful
        assert spin_until(lambda: subscribers() == 1)
        assert node.set_parameters([Parameter('controller', value='mpc')])[0].successful
        assert spin_until(lambda: subscribers() == 0)
    finally:
        watcher.destroy(executor)
        _stop(executor, node)


def test_goal_reached_commands_zero_until_it_is_false_again(context, executor, spin_until):
    node = _start(context, executor, trigger='input', dwell_time=0.0, sync_tolerance=0.0)
    driver, (commands, stamped, modes, paths) = _driver(context, executor)
    goal = driver.node.create_publisher(Bool, 'goal_reached', LATCHED_QOS)
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands)
        assert commands[-1] < -0.01
        goal.publish(Bool(data=True))
        assert spin_until(lambda: node.goal_reached)
        driver.send_mpc_inputs(1.2)
        assert spin_until(lambda: len(commands) == 2)
        assert commands[-1] == 0.0
        assert node.diagnostics.level == 'OK'
        assert node.diagnostics.message == 'goal reached: commanding 0.0'
        assert node.diagnostics.values['goal_reached'] is True
        goal.publish(Bool(data=False))
        assert spin_until(lambda: not node.goal_reached)
        driver.send_mpc_inputs(1.4)
        assert spin_until(lambda: len(commands) == 3)
        assert commands[-1] < -0.01
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def _direct(context, executor, spin_until, monkeypatch, **overrides):
    """
    Return a node fed straight by a driver (its callbacks, in the order sent), and a list.

    The list gets the first x of the reference preview each MPC step lays its prediction along
    (the reference the step used), for the driver, which subscribes to ``predicted_path``.
    """
    node = SwitchingMpc(context=context, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides.items()])
    driver = Driver(context, executor, (), ('predicted_path',), 'switching_mpc_direct')
    assert spin_until(lambda: node._path_pub.get_subscription_count() > 0)
    driver.deliver({'tracking_error': node._on_error, 'tracking_reference': node._on_reference,
                    'slip_estimate': node._on_slip, 'joint_states': node._on_joint_states,
                    'odom': node._on_odom})
    used = []
    laid = switching_mpc.predicted_poses

    def spy(xy, *args):
        used.append(float(xy[0][0]))
        return laid(xy, *args)
    monkeypatch.setattr(switching_mpc, 'predicted_poses', spy)
    return node, driver, used


def _state_without_reference(driver, stamp, errors):
    driver.send_pose(stamp, 0.0, errors[0], 0.0)
    driver.send_slip(stamp, 0.01, 0.01)
    driver.send_error(stamp, errors)


def _answered(node):
    return round(stamp_to_seconds(node._last_command_msg.header.stamp), 9)


def test_a_timer_step_takes_the_tracking_reference_of_the_errors_stamp(context, executor,
                                                                       spin_until, monkeypatch):
    # tracking_error publishes the errors, then the reference of the same stamp: a timer step
    # between the two takes the newest stamp that both came for, not the new errors with the
    # previous reference.
    node, driver, used = _direct(context, executor, spin_until, monkeypatch, trigger='timer',
                                 dwell_time=0.0)
    try:
        _state_without_reference(driver, 1.0, (0.1, 0.0, 0.0))
        driver.send_reference(1.0, x=0.0)
        node._on_timer()
        assert (used[-1], _answered(node)) == (0.0, 1.0) and node.last_command < -0.01
        _state_without_reference(driver, 1.2, (-0.1, 0.0, 0.0))  # its reference: not yet
        node._on_timer()
        assert (used[-1], _answered(node)) == (0.0, 1.0) and node.last_command < -0.01
        driver.send_reference(1.2, x=5.0)
        node._on_timer()
        assert (used[-1], _answered(node)) == (5.0, 1.2) and node.last_command > 0.01
    finally:
        driver.destroy(executor)
        node.destroy_node()


def test_an_input_step_waits_for_the_tracking_reference_of_its_stamp(context, executor,
                                                                     spin_until, monkeypatch):
    # In real time (sync_tolerance 0.05 s) the reference of the previous stamp, 20 ms older,
    # is within the tolerance of the new errors: they are answered with their own reference.
    node, driver, used = _direct(context, executor, spin_until, monkeypatch, trigger='input',
                                 dwell_time=0.0, sync_tolerance=0.05, control_period=0.02)
    driver.reference_spacing = 0.02
    try:
        _state_without_reference(driver, 1.0, (0.1, 0.0, 0.0))
        driver.send_reference(1.0, x=0.0)
        assert node.commands == 1 and used == [0.0]
        _state_without_reference(driver, 1.02, (-0.1, 0.0, 0.0))
        assert node.commands == 1, 'answered with the reference of 1.00 s'
        driver.send_reference(1.02, x=5.0)
        assert node.commands == 2 and used[-1] == 5.0 and _answered(node) == 1.02
        assert node.last_command > 0.01
    finally:
        driver.destroy(executor)
        node.destroy_node()


def test_the_input_trigger_answers_a_state_that_falls_a_rounding_short_of_the_control_instant(
        context, executor, spin_until, monkeypatch):
    # 50 Hz states, T_s 0.2 s: the state of the next control instant may be stamped 0.19999 s
    # after the last answered one. It is answered (within half the states' spacing), not the
    # one after it, which would drift every command by a state and leave gaps.
    node, driver, _ = _direct(context, executor, spin_until, monkeypatch, trigger='input',
                              dwell_time=0.0, sync_tolerance=0.05)
    try:
        answered = set()
        for k in range(21):
            stamp = round(1.0 + 0.02 * k - (1e-5 if k == 10 else 0.0), 9)
            _state_without_reference(driver, stamp, (0.0, 0.0, 0.0))
            driver.send_reference(stamp)
            if node._last_command_msg is not None:
                answered.add(_answered(node))
        assert sorted(answered) == [1.0, 1.19999, 1.4]
        assert node.instants.skipped == 18
    finally:
        driver.destroy(executor)
        node.destroy_node()


@pytest.mark.parametrize('identifying, estimated',
                         [(True, True), (False, False), (True, False)])
def test_the_identification_fits_after_the_command_is_out_and_the_status_only_reports(
        context, executor, spin_until, monkeypatch, identifying, estimated):
    # The first step has a fit due. Once a fit gave an estimate (or not identifying: the fit is
    # for the diagnostics), its command is published first and the fit follows in the same
    # callback; until then, identifying, the fit comes first, so that the first estimate acts
    # on that command. The status timer only reports the last fit.
    node = _start(context, executor, trigger='input', sync_tolerance=0.0,
                  actuator_identification=identifying)
    driver, (commands, *_) = _driver(context, executor)
    if estimated:
        node.controller.identifier.estimate = ActuatorEstimate(
            time_constant=0.0, delay=0.0, residual=0.0, samples=20, stamp=0.0)
    events = []
    publish, fit = node._command_pub.publish, node.controller.identifier.fit
    monkeypatch.setattr(node._command_pub, 'publish',
                        lambda msg: events.append('command') or publish(msg))
    monkeypatch.setattr(node.controller.identifier, 'fit', lambda: events.append('fit') or fit())
    expected = ['fit', 'command'] if identifying and not estimated else ['command', 'fit']
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: commands)
        assert events == expected
        node._on_status_timer()
        assert events == expected, 'the status timer must not fit'
        assert ('identified_time_constant_s' in node.diagnostics.values) == estimated
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_a_failing_identification_fit_is_reported_and_sends_no_second_command(
        context, executor, spin_until, monkeypatch):
    # Once a fit gave an estimate, the fit runs once the command is out: its failure must
    # neither send a 0.0 for the same stamp nor count as a refused step.
    node = _start(context, executor, trigger='input', sync_tolerance=0.0)
    driver, (commands, *_) = _driver(context, executor)
    node.controller.identifier.estimate = ActuatorEstimate(
        time_constant=0.0, delay=0.0, residual=0.0, samples=20, stamp=0.0)

    def fail(now):
        raise ValueError('the fitted lag is beyond the model')
    monkeypatch.setattr(node.controller, 'after_step', fail)
    sent, publish = [], node._command_pub.publish
    monkeypatch.setattr(node._command_pub, 'publish',
                        lambda msg: sent.append(msg.velocity[0]) or publish(msg))
    try:
        driver.send_mpc_inputs(1.0)
        assert spin_until(lambda: node.diagnostics.rejected['identification'] == 1)
        assert len(sent) == 1 and sent[0] != 0.0, sent
        assert spin_until(lambda: commands) and commands[0] == sent[0]
        assert node.diagnostics.rejected['control'] == 0
        assert 'beyond the model' in node.diagnostics.reasons['identification']
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def _wall():
    return time.time()  # the node clock (system time, no use_sim_time)


def test_the_event_trigger_answers_each_control_instant_once_with_the_age_on_the_node_clock(
        context, executor, spin_until, monkeypatch):
    # Real time: 50 Hz states stamped on the wall clock, T_s 0.2 s, a dead time of 0.1 s. As
    # the input trigger, one step per control instant on the arrival of its inputs; unlike it,
    # now is the node clock, so the state is predicted over the measurement's age too.
    node, driver, _ = _direct(context, executor, spin_until, monkeypatch, trigger='event',
                              dwell_time=0.0, sync_tolerance=0.05, actuator_delay=0.1,
                              actuator_identification=False)
    try:
        base = round(_wall() - 0.6, 3)
        answered = []
        for k in range(25):
            stamp = round(base + 0.02 * k, 9)
            sent = _wall()
            _state_without_reference(driver, stamp, (0.1, 0.0, 0.0))
            driver.send_reference(stamp)
            if node.commands > len(answered):
                answered.append(_answered(node))
                assert node.controller.compensated >= sent - stamp + 0.1 - 1e-6
                assert math.isfinite(node.last_command) and node.last_command < -0.01
        assert answered == pytest.approx([base, base + 0.2, base + 0.4], abs=1e-6)
        assert node.commands == 3 and node.instants.skipped == 22
    finally:
        driver.destroy(executor)
        node.destroy_node()


def test_the_event_trigger_pairs_the_errors_with_the_odometry_of_their_stamp_when_lagging(
        context, executor, spin_until, monkeypatch):
    # The chain lags 0.1 s behind the odometry, more than sync_tolerance: the newest odometry
    # is too new for the errors, the one of their stamp is kept and paired.
    node, driver, _ = _direct(context, executor, spin_until, monkeypatch, trigger='event',
                              dwell_time=0.0, sync_tolerance=0.05)
    gammas = []
    step = node.controller.step
    monkeypatch.setattr(node.controller, 'step',
                        lambda errors, gamma, *args, **kw: gammas.append(gamma)
                        or step(errors, gamma, *args, **kw))
    try:
        base = round(_wall() - 0.5, 3)
        for k in range(6):
            driver.send_pose(round(base + 0.02 * k, 9), 0.0, 0.1, 0.0, gamma=0.01 * k)
        driver.send_slip(base, 0.01, 0.01)
        driver.send_reference(base)
        driver.send_error(base, (0.1, 0.0, 0.0))
        assert node.commands == 1 and gammas == [0.0]
        assert _answered(node) == pytest.approx(base, abs=1e-6)
    finally:
        driver.destroy(executor)
        node.destroy_node()


def test_the_event_watchdog_steps_on_the_newest_inputs_then_commands_zero_and_recovers(
        context, executor, spin_until):
    # Inputs stop: after control_period + watchdog_margin without a control instant the node
    # steps as the timer trigger does, on the newest inputs, then after input_timeout commands
    # 0.0 with an ERROR; fresh inputs are answered on their arrival again.
    node = _start(context, executor, trigger='event', control_period=0.05, watchdog_margin=0.02,
                  input_timeout=1.5, slip_timeout=1.5, dwell_time=0.0, sync_tolerance=0.05)
    driver, (commands, stamped, modes, paths) = _driver(context, executor, spacing=0.05)
    try:
        stamp = _wall()
        driver.send_mpc_inputs(stamp)
        assert spin_until(lambda: commands and commands[-1] < -0.01)
        assert spin_until(lambda: len(stamped) >= 1)
        assert stamp_to_seconds(stamped[0].header.stamp) == pytest.approx(stamp, abs=1e-6)
        # Silence: the watchdog steers on the newest inputs before the timeout...
        assert spin_until(lambda: len(commands) >= 3 and not node.stale)
        assert all(u < -0.01 for u in commands[:3]) and node.watchdog_steps >= 2
        # ... and commands 0.0 with an ERROR after it.
        assert spin_until(lambda: commands[-1] == 0.0 and node.stale, 6.0)
        assert spin_until(lambda: node.diagnostics.level == 'ERROR')
        assert 'commanding 0.0' in node.diagnostics.message
        assert all(math.isfinite(u) for u in commands)
        count = len(stamped)
        fresh = _wall()
        driver.send_mpc_inputs(fresh)
        assert spin_until(lambda: any(
            stamp_to_seconds(m.header.stamp) == pytest.approx(fresh, abs=1e-6)
            for m in stamped[count:]))
        assert commands[-1] < -0.01
        assert spin_until(lambda: node.diagnostics.level != 'ERROR')
    finally:
        driver.destroy(executor)
        _stop(executor, node)


def test_the_event_trigger_starts_over_when_time_goes_back_for_longer_than_input_timeout(
        context, executor, spin_until, monkeypatch):
    # A source restarted with an older timeline: its first stamps are refused as out of order,
    # and once they kept coming for input_timeout the node starts over and answers them.
    node, driver, _ = _direct(context, executor, spin_until, monkeypatch, trigger='event',
                              dwell_time=0.0, sync_tolerance=0.05, input_timeout=0.1)
    try:
        base = round(_wall(), 3)
        _state_without_reference(driver, base, (0.1, 0.0, 0.0))
        driver.send_reference(base)
        assert node.commands == 1 and _answered(node) == pytest.approx(base, abs=1e-6)
        stamp = base - 5.0
        deadline = time.monotonic() + 5.0
        while _answered(node) > base - 1.0 and time.monotonic() < deadline:
            stamp = round(stamp + 0.02, 9)
            _state_without_reference(driver, stamp, (0.1, 0.0, 0.0))
            driver.send_reference(stamp)
            executor.spin_once(timeout_sec=0.02)
        assert _answered(node) < base - 1.0, 'the new timeline was never answered'
        assert node.diagnostics.rejected['tracking_error'] > 0
        assert node.commands == 2 and math.isfinite(node.last_command)
    finally:
        driver.destroy(executor)
        node.destroy_node()
