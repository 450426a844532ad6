"""kinematic_sim in process: lockstep answers, watchdog, NaN commands, parameters."""

import math
import os

from diagnostic_msgs.msg import DiagnosticStatus
from lhd_smpc.nodes.conversions import pose_yaw, stamp_to_seconds
from lhd_smpc.nodes.kinematic_sim import KinematicSim, SPECS
from lhd_smpc.nodes.parameters import ParameterError, SHARED_PARAMETERS
from lhd_smpc.nodes.qos import sensor_qos
from lhd_smpc.vehicle import (GAMMA, integrate, Simulator, THETA, VehicleParams, X, Y,
                              yaw_rate)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from topic_driver import Driver
import yaml

CONFIG = os.path.join(os.path.dirname(__file__), '..', 'config', 'kinematic_sim.yaml')

LOCKSTEP = [Parameter('mode', value='lockstep'), Parameter('resend_period', value=0.05),
            Parameter('start_time', value=5.0), Parameter('slip.type', value='constant'),
            Parameter('slip.beta', value=[0.03]), Parameter('slip.alpha_equal', value=False),
            Parameter('slip.alpha', value=[0.01]), Parameter('initial.x', value=1.0),
            Parameter('initial.y', value=2.0), Parameter('initial.yaw', value=0.3),
            Parameter('initial.articulation', value=0.1)]


OUTPUTS = ('odom', 'joint_states', 'true_slip', '/clock', '/diagnostics')


@pytest.fixture
def make(context, executor):
    nodes = []

    def build(overrides, **kwargs):
        sim = KinematicSim(context=context, parameter_overrides=overrides, **kwargs)
        nodes.append(sim)
        executor.add_node(sim)
        probe = Driver(context, executor, ('cmd_articulation',), OUTPUTS, 'probe')
        nodes.append(probe.node)
        return sim, probe
    try:
        yield build
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


def test_lockstep_answers_a_command_with_the_core_next_state(make, spin_until):
    sim, probe = make(LOCKSTEP)
    assert spin_until(lambda: 5.0 in probe.stamps() and probe.at(5.0, 'joint_states')
                      and probe.at(5.0, 'true_slip'))
    first = probe.at(5.0, 'odom')[0]
    assert (first.pose.pose.position.x, first.pose.pose.position.y) == (1.0, 2.0)
    assert pose_yaw(first.pose.pose) == pytest.approx(0.3)
    probe.send_command(0.3)
    assert spin_until(lambda: probe.at(5.2, 'odom') and probe.at(5.2, 'joint_states')
                      and probe.at(5.2, 'true_slip'))
    expected, _ = integrate((1.0, 2.0, 0.3, 0.1), 2.0, 0.3, 0.01, 0.03, 0.2, VehicleParams())
    odom = probe.at(5.2, 'odom')[0]
    joints = probe.at(5.2, 'joint_states')[0]
    slip = probe.at(5.2, 'true_slip')[0]
    assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base_link'
    assert odom.pose.pose.position.x == pytest.approx(expected[X], abs=1e-12)
    assert odom.pose.pose.position.y == pytest.approx(expected[Y], abs=1e-12)
    assert pose_yaw(odom.pose.pose) == pytest.approx(expected[THETA], abs=1e-9)
    assert joints.name == ['articulation_joint']
    assert joints.position[0] == pytest.approx(expected[GAMMA], abs=1e-12)
    assert joints.velocity[0] == pytest.approx(0.3)
    assert (slip.vector.x, slip.vector.y) == (0.03, 0.01)
    # Twist as wheel odometry: v along the body, no lateral part, eq. 14 yaw rate.
    assert odom.twist.twist.linear.x == 2.0 and odom.twist.twist.linear.y == 0.0
    assert odom.twist.twist.angular.z == pytest.approx(
        float(yaw_rate(expected[GAMMA], 2.0, 0.3, 0.01, 0.03, VehicleParams())))
    # Two more commands: exactly one control period each, in order.
    probe.send_command(-0.1)
    assert spin_until(lambda: probe.at(5.4, 'odom'))
    probe.send_command(0.0)
    assert spin_until(lambda: probe.at(5.6, 'odom'))
    new = sorted({s for s in probe.stamps() if s > 5.0})
    assert new == pytest.approx([5.2, 5.4, 5.6])
    assert sim.steps == 3 and sim.sim.time == pytest.approx(0.6)


def test_lockstep_publishes_each_piece_of_the_period_with_its_stamp(make, spin_until):
    sim, probe = make(LOCKSTEP + [Parameter('measurements_per_command', value=4)])
    assert spin_until(lambda: probe.at(5.0, 'odom'))
    probe.send_command(0.3)
    assert spin_until(lambda: probe.at(5.2, 'odom') and probe.at(5.2, 'joint_states'))
    assert sorted({s for s in probe.stamps() if s > 5.0}) == pytest.approx(
        [5.05, 5.1, 5.15, 5.2], abs=1e-9)
    for piece in range(1, 5):
        expected, _ = integrate((1.0, 2.0, 0.3, 0.1), 2.0, 0.3, 0.01, 0.03, 0.05 * piece,
                                VehicleParams())
        stamp = 5.0 + 0.05 * piece
        odom, joints = probe.at(stamp, 'odom')[0], probe.at(stamp, 'joint_states')[0]
        assert odom.pose.pose.position.x == pytest.approx(expected[X], abs=1e-12)
        assert odom.pose.pose.position.y == pytest.approx(expected[Y], abs=1e-12)
        assert joints.position[0] == pytest.approx(expected[GAMMA], abs=1e-12)
        assert joints.velocity[0] == pytest.approx(0.3)
    # One command, one step of the loop; the next command starts at the control instant.
    assert sim.steps == 1 and sim.sim.time == pytest.approx(0.2)
    probe.send_command(0.0)
    assert spin_until(lambda: probe.at(5.4, 'odom'))
    assert len({s for s in probe.stamps() if s > 5.0}) == 8


def test_lockstep_resends_the_same_state_and_publishes_clock(make, spin_until):
    sim, probe = make(LOCKSTEP + [Parameter('publish_clock', value=True)])
    assert spin_until(lambda: len(probe.at(5.0, 'odom')) >= 3 and probe.received['/clock'])
    repeats = probe.at(5.0, 'odom')
    assert all(m.pose.pose.position.x == repeats[0].pose.pose.position.x for m in repeats)
    assert stamp_to_seconds(probe.received['/clock'][-1].clock) == 5.0
    probe.send_command(0.1)
    clock = probe.received['/clock']
    assert spin_until(lambda: clock and stamp_to_seconds(clock[-1].clock) > 5.1)
    assert stamp_to_seconds(probe.received['/clock'][-1].clock) == pytest.approx(5.2)
    assert sim.sim.time == pytest.approx(0.2)


def test_nan_command_changes_nothing_and_is_counted(make, spin_until):
    sim, probe = make(LOCKSTEP)
    assert spin_until(lambda: probe.received['odom'])
    before = sim.sim.state
    probe.send_command(math.nan)
    assert spin_until(lambda: sim.diagnostics.rejected['command'] == 1)
    probe.send_command(math.inf)
    assert spin_until(lambda: sim.diagnostics.rejected['command'] == 2)
    np.testing.assert_array_equal(sim.sim.state, before)
    assert sim.sim.time == 0.0 and sim.steps == 0
    assert all(stamp_to_seconds(m.header.stamp) == 5.0 for m in probe.received['odom'])
    probe.send_command(0.2)
    assert spin_until(lambda: probe.at(5.2, 'odom'))
    assert 'non-finite' in sim.diagnostics.reasons['command']


def test_lockstep_pairs_a_command_with_its_state_by_stamp(make, spin_until):
    sim, probe = make(LOCKSTEP)
    assert spin_until(lambda: probe.at(5.0, 'odom'))
    for count, stamp in enumerate((4.8, 5.2), start=1):  # a late duplicate; a state not sent
        probe.send_command(0.3, stamp=stamp)
        assert spin_until(lambda: sim.diagnostics.rejected['command'] == count), stamp
        assert 'answers another state' in sim.diagnostics.reasons['command']
    assert sim.steps == 0 and sim.sim.time == 0.0
    probe.send_command(0.3, stamp=5.0)
    assert spin_until(lambda: probe.at(5.2, 'odom'))
    assert sim.steps == 1
    probe.send_command(0.3, stamp=5.0)  # answered already: refused, one step per state
    assert spin_until(lambda: sim.diagnostics.rejected['command'] == 3)
    assert sim.steps == 1 and sim.sim.time == pytest.approx(0.2)


def test_realtime_watchdog_engages_and_releases(make, spin_until):
    sim, probe = make([Parameter('mode', value='realtime'), Parameter('publish_rate', value=50.0),
                       Parameter('command_timeout', value=1.0),
                       Parameter('slip.type', value='constant'),
                       Parameter('slip.beta', value=[0.0])])

    def rate():
        joints = probe.received['joint_states']
        return joints[-1].velocity[0] if joints else None

    probe.send_command(0.2)
    assert spin_until(lambda: rate() == pytest.approx(0.2) and not sim.watchdog)
    assert sim.diagnostics.level == 'OK'
    # No more commands: after command_timeout the rate drops to 0 and diagnostics report ERROR.
    assert spin_until(lambda: sim.watchdog and rate() == 0.0, timeout=6.0)
    assert sim.diagnostics.level == 'ERROR'
    assert spin_until(lambda: any(s.level == DiagnosticStatus.ERROR and 'no command' in s.message
                                  for m in probe.received['/diagnostics'] for s in m.status),
                      timeout=6.0)
    gamma = sim.sim.state[GAMMA]
    assert spin_until(lambda: len(probe.received['joint_states']) > 10)
    assert sim.sim.state[GAMMA] == gamma
    # Commands come back: released.
    probe.send_command(-0.2)
    assert spin_until(lambda: rate() == pytest.approx(-0.2) and not sim.watchdog)
    assert sim.diagnostics.level == 'OK'
    stamps = probe.stamps()
    assert np.all(np.diff(stamps) > 0.0)
    assert sim.sim.distance == pytest.approx(2.0 * sim.sim.time)


def test_joint_states_of_a_measurement_go_out_before_its_odometry(make, spin_until, context,
                                                                  executor):
    # A consumer that fires on odometry (slip_estimator, tracking_error) then finds the
    # articulation of the same stamp, in real time too, not the one of the tick before.
    make([Parameter('mode', value='realtime'), Parameter('publish_rate', value=100.0)])
    published = {'odom': {}, 'joint_states': {}}
    listener = rclpy.create_node('order_listener', context=context)

    def record(topic):
        def take(msg, info):
            published[topic][stamp_to_seconds(msg.header.stamp)] = info['source_timestamp']
        return take
    listener.create_subscription(Odometry, 'odom', record('odom'), sensor_qos(depth=50))
    listener.create_subscription(JointState, 'joint_states', record('joint_states'),
                                 sensor_qos(depth=50))
    executor.add_node(listener)
    try:
        assert spin_until(lambda: len(set(published['odom']) & set(published['joint_states']))
                          >= 30, timeout=10.0)
        both = set(published['odom']) & set(published['joint_states'])
        assert all(published['joint_states'][stamp] <= published['odom'][stamp]
                   for stamp in both)
    finally:
        executor.remove_node(listener)
        listener.destroy_node()


def test_noise_goes_to_the_published_state_only(make, spin_until):
    sim, probe = make(LOCKSTEP + [Parameter('noise.position_std', value=0.05),
                                  Parameter('noise.heading_std', value=0.01),
                                  Parameter('noise.articulation_std', value=0.01),
                                  Parameter('seed', value=3)])
    assert spin_until(lambda: probe.received['odom'] and probe.received['joint_states'])
    odom = probe.received['odom'][0]
    assert odom.pose.pose.position.x != 1.0 and odom.pose.pose.position.y != 2.0
    assert probe.received['joint_states'][0].position[0] != 0.1
    assert abs(odom.pose.pose.position.x - 1.0) < 0.5
    assert odom.pose.covariance[0] == pytest.approx(0.0025)
    assert odom.pose.covariance[35] == pytest.approx(1e-4)
    np.testing.assert_array_equal(sim.sim.state, [1.0, 2.0, 0.3, 0.1])


@pytest.mark.parametrize('overrides, reason', [
    ([Parameter('l_f', value=-1.0)], 'l_f'),
    ([Parameter('gamma_min', value=0.5), Parameter('gamma_max', value=0.2)], 'gamma_min'),
    ([Parameter('initial.articulation', value=1.0)], 'initial.articulation'),
    ([Parameter('slip.beta', value=[0.01, 0.02])], 'slip.beta'),
    ([Parameter('slip.type', value='mud')], 'slip.type'),
    ([Parameter('noise.position_std', value=math.nan)], 'noise.position_std'),
    ([Parameter('mode', value='fast')], 'mode'),
    ([Parameter('control_period', value=1e-3), Parameter('measurements_per_command', value=1000)],
     'measurements_per_command'),
])
def test_invalid_parameters_are_refused_at_start(context, overrides, reason):
    with pytest.raises(ParameterError, match=reason.replace('.', r'\.')):
        KinematicSim(context=context, parameter_overrides=overrides)


def test_invalid_live_parameters_are_refused_valid_ones_applied(make, spin_until):
    sim, probe = make(LOCKSTEP)
    for parameter, reason in ((Parameter('slip.beta', value=[0.01, 0.02]), 'slip.beta'),
                              (Parameter('speed', value=math.nan), 'speed'),
                              (Parameter('slip.beta', value=[0.9]), 'slip.beta'),
                              (Parameter('noise.heading_std', value=-1.0), 'noise.heading_std'),
                              (Parameter('l_f', value=2.0), 'l_f')):
        result = sim.set_parameters([parameter])[0]
        assert not result.successful, parameter.name
        assert reason in result.reason
    assert list(sim.get_parameter('slip.beta').value) == [0.03]
    assert (sim.sim.alpha, sim.sim.beta, sim.sim.speed) == (0.01, 0.03, 2.0)
    assert sim.set_parameters([Parameter('speed', value=1.0)])[0].successful
    assert sim.set_parameters([Parameter('slip.beta', value=[0.05])])[0].successful
    assert sim.sim.speed == 1.0 and sim.sim.beta == 0.05
    assert spin_until(lambda: probe.at(5.0, 'odom'))  # the state the command answers
    probe.send_command(0.0)
    # true_slip goes out before odom: wait for both.
    assert spin_until(lambda: probe.at(5.2, 'true_slip') and probe.at(5.2, 'odom'))
    assert probe.at(5.2, 'true_slip')[0].vector.x == 0.05
    assert probe.at(5.2, 'odom')[0].twist.twist.linear.x == 1.0


def test_config_file_holds_the_defaults_and_loads(context):
    with open(CONFIG) as stream:
        tree = yaml.safe_load(stream)['kinematic_sim']['ros__parameters']

    def flatten(prefix, node):
        for key, value in node.items():
            if isinstance(value, dict):
                yield from flatten(f'{prefix}{key}.', value)
            else:
                yield f'{prefix}{key}', value
    flat = dict(flatten('', tree))
    own = [spec for spec in SPECS if spec.name not in SHARED_PARAMETERS]  # in a scenario's /**
    assert flat == {spec.name: spec.default for spec in own}
    for spec in own:
        assert type(flat[spec.name]) is type(spec.default), spec.name
    sim = KinematicSim(context=context, cli_args=['--ros-args', '--params-file', CONFIG])
    try:
        assert list(sim.get_parameter('slip.times').value) == flat['slip.times']
        assert sim.sim.beta == 0.01
    finally:
        sim.destroy_node()


def test_the_speed_profile_drives_the_plant_and_odometry_reports_it_signed(make, spin_until):
    sim, probe = make(LOCKSTEP + [
        Parameter('speed_profile.type', value='time'),
        Parameter('speed_profile.breaks', value=[0.0, 0.4, 0.8]),
        Parameter('speed_profile.values', value=[2.0, 0.0, -1.0])])
    assert spin_until(lambda: 5.0 in probe.stamps(), 5.0)
    assert probe.at(5.0, 'odom')[0].twist.twist.linear.x == 2.0
    speeds = []
    for step in range(1, 7):
        probe.send_command(0.0)
        stamp = 5.0 + 0.2 * step
        assert spin_until(lambda: probe.at(stamp, 'odom'), 5.0)
        speeds.append(probe.at(stamp, 'odom')[-1].twist.twist.linear.x)
    # Each period drives the profile at its middle: 0.1, 0.3, 0.5, ... s.
    np.testing.assert_allclose(speeds, [1.5, 0.5, -0.25, -0.75, -1.0, -1.0], atol=1e-12)
    assert sim.sim.speed == -1.0
    assert not sim.set_parameters([Parameter('speed_profile.breaks', value=[0.0, 0.0, 1.0])])[
        0].successful


def test_lockstep_actuator_lag_and_dead_time_reach_joint_states_not_the_command(make,
                                                                                spin_until):
    sim, probe = make(LOCKSTEP + [Parameter('actuator_time_constant', value=0.3),
                                  Parameter('actuator_delay', value=0.1),
                                  Parameter('initial.articulation', value=0.0)])
    assert spin_until(lambda: probe.at(5.0, 'odom'))
    probe.send_command(0.2)
    assert spin_until(lambda: probe.at(5.2, 'joint_states'))
    probe.send_command(0.2)
    assert spin_until(lambda: probe.at(5.4, 'joint_states'))
    tau, delay = 0.3, 0.1

    def gamma(t):
        s = max(t - delay, 0.0)
        return 0.2 * (s - tau * (1.0 - math.exp(-s / tau)))
    for t in (0.2, 0.4):
        joints = probe.at(5.0 + t, 'joint_states')[0]
        assert joints.position[0] == pytest.approx(gamma(t), abs=1e-12)
        # The mean rate the hinge turned at over the period: well below the command.
        assert joints.velocity[0] == pytest.approx((gamma(t) - gamma(t - 0.2)) / 0.2,
                                                   abs=1e-12)
        assert joints.velocity[0] < 0.2 - 0.03


def test_lockstep_glitch_moves_the_published_pose_for_its_duration(make, spin_until):
    sim, probe = make(LOCKSTEP + [Parameter('localization.glitch_offset', value=[0.0, 0.5]),
                                  Parameter('localization.glitch_start', value=0.2),
                                  Parameter('localization.glitch_duration', value=0.3)])
    assert spin_until(lambda: probe.at(5.0, 'odom'))
    for k in range(1, 5):
        probe.send_command(0.0)
        assert spin_until(lambda: probe.at(5.0 + 0.2 * k, 'odom'))
    offsets = []
    for k in range(5):
        odom = probe.at(5.0 + 0.2 * k, 'odom')[0]
        offsets.append(odom.pose.pose.position.y - true_y(sim, k))
    assert offsets[0] == 0.0 and offsets[3] == 0.0 and offsets[4] == 0.0
    assert offsets[1] == pytest.approx(0.5) and offsets[2] == pytest.approx(0.5)


def true_y(sim, k):
    """Return the true y at control instant k of a LOCKSTEP run with u = 0 (core)."""
    core = Simulator(sim.sim.params, state=(1.0, 2.0, 0.3, 0.1), slip=sim.sim.slip)
    for _ in range(k):
        core.advance(0.0, 0.2)
    return core.state[Y]


def test_realtime_localization_latency_delays_odom_with_its_true_stamp(make, spin_until):
    received = []
    sim, probe = make([Parameter('mode', value='realtime'), Parameter('publish_rate', value=50.0),
                       Parameter('localization.latency', value=0.15)])
    probe.node.create_subscription(
        Odometry, 'odom', lambda msg: received.append(
            (sim.get_clock().now().nanoseconds * 1e-9, stamp_to_seconds(msg.header.stamp))),
        sensor_qos('reliable'))
    assert spin_until(lambda: len(received) >= 10)
    ages = [now - stamp for now, stamp in received]
    assert min(ages) >= 0.15 - 1e-6
    assert all(np.diff([stamp for _, stamp in received]) > 0.0)


@pytest.mark.parametrize('name, value', [('localization.latency', 0.1),
                                         ('localization.dropout_probability', 0.1)])
def test_lockstep_refuses_latency_and_dropouts(context, name, value):
    with pytest.raises(ParameterError, match=f'{name}: needs mode realtime'.replace('.', r'\.')):
        KinematicSim(context=context, parameter_overrides=[Parameter(name, value=value)])


def test_realtime_dropouts_leave_gaps_in_the_odometry(make, spin_until):
    sim, probe = make([Parameter('mode', value='realtime'), Parameter('publish_rate', value=50.0),
                       Parameter('localization.dropout_probability', value=0.5),
                       Parameter('seed', value=5)])
    assert spin_until(lambda: sim.localization.dropped >= 5 and len(probe.received['odom']) >= 5)
    gaps = np.diff(probe.stamps())
    assert gaps.max() > 1.5 / 50.0, 'a lost fix leaves a gap of two ticks or more'
    # The two travel together.
    assert abs(len(probe.received['odom']) - len(probe.received['joint_states'])) <= 1


def test_lockstep_outliers_jump_the_published_position_by_their_size(make, spin_until):
    sim, probe = make(LOCKSTEP + [Parameter('localization.outlier_probability', value=0.5),
                                  Parameter('localization.outlier_size', value=1.0),
                                  Parameter('seed', value=2),
                                  Parameter('measurements_per_command', value=10)])
    assert spin_until(lambda: probe.at(5.0, 'odom'))
    probe.send_command(0.0)
    assert spin_until(lambda: probe.at(5.2, 'odom'))
    core = Simulator(sim.sim.params, state=(1.0, 2.0, 0.3, 0.1), slip=sim.sim.slip)
    truth = {}
    for k in range(1, 11):
        core.advance(0.0, 0.02)
        truth[k] = core.state
    jumps = []
    for odom in probe.received['odom']:
        k = round((stamp_to_seconds(odom.header.stamp) - 5.0) / 0.02)
        if k in truth:
            jumps.append(math.hypot(odom.pose.pose.position.x - truth[k][X],
                                    odom.pose.pose.position.y - truth[k][Y]))
    jumped = [j for j in jumps if j > 1e-6]
    assert jumps and jumped, 'half the fixes jump'
    assert jumped == pytest.approx([1.0] * len(jumped), abs=1e-9)
