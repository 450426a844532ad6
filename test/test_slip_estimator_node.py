"""slip_estimator in process: convergence behind kinematic_sim, bad input, reset, parameters."""

import math
import os

from diagnostic_msgs.msg import DiagnosticStatus
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.nodes.conversions import (articulation_command, pose_yaw, slip_covariance_of,
                                        slip_of, stamp_to_seconds)
from lhd_smpc.nodes.kinematic_sim import KinematicSim
from lhd_smpc.nodes.parameters import ParameterError, SHARED_PARAMETERS
from lhd_smpc.nodes.slip_estimator import (FILTER_PARAMETERS, PARAMETERS, SETTINGS_FIELDS,
                                           SlipEstimator)
from lhd_smpc.vehicle import integrate, steady_articulation, VehicleParams
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
from topic_driver import Driver
import yaml

CONFIG = os.path.join(os.path.dirname(__file__), '..', 'config', 'slip_estimator.yaml')
PARAMS = VehicleParams()
LOCKSTEP = [Parameter('sync_tolerance', value=0.0)]


INPUTS = ('odom', 'joint_states', 'cmd_articulation')
OUTPUTS = ('slip_estimate', 'joint_states', 'odometry/filtered', 'odometry/gated', '/diagnostics')


@pytest.fixture
def make(context, executor):
    nodes = []

    def build(node_class, overrides=(), **kwargs):
        node = node_class(context=context, parameter_overrides=list(overrides), **kwargs)
        nodes.append(node)
        executor.add_node(node)
        return node

    def probe():
        made = Driver(context, executor, INPUTS, OUTPUTS, 'slip_probe')
        nodes.append(made.node)
        return made
    build.probe = probe
    try:
        yield build
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


class Vehicle:
    """The core plant with seeded measurement noise, driven straight or on a steady turn."""

    def __init__(self, beta, alpha, seed=0, gamma=0.0):
        self.state = np.array((0.0, 0.0, 0.0, gamma))
        self.alpha, self.beta = alpha, beta
        self.rng = np.random.default_rng(seed)
        self.scale = np.array((0.02, 0.02, 0.005, 0.002))

    def advance(self, duration, speed=2.0, rate=0.0):
        self.state, _ = integrate(self.state, speed, rate, self.alpha, self.beta, duration,
                                  PARAMS)

    def measure(self):
        return self.state + self.rng.normal(0.0, 1.0, 4) * self.scale


def _lockstep(make, spin_until):
    """Start a lockstep slip_estimator and a connected probe; return both."""
    estimator = make(SlipEstimator, LOCKSTEP)
    probe = make.probe()
    assert spin_until(lambda: probe.connected('odom', 'joint_states'), 5.0)
    return estimator, probe


def _first_estimate(make, spin_until, vehicle):
    """:func:`_lockstep`, then one measurement of ``vehicle`` at 1 s, fused and received."""
    estimator, probe = _lockstep(make, spin_until)
    probe.send_pose(1.0, *vehicle.measure())
    assert spin_until(lambda: estimator.published == 1
                      and len(probe.received['slip_estimate']) == 1, 5.0)
    return estimator, probe


def test_converges_to_the_constant_slip_of_kinematic_sim(make, spin_until):
    beta, alpha = 0.03, 0.01
    estimator = make(SlipEstimator, LOCKSTEP)
    probe = make.probe()
    sim = make(KinematicSim, [
        Parameter('mode', value='lockstep'), Parameter('start_time', value=100.0),
        Parameter('resend_period', value=0.1), Parameter('slip.type', value='constant'),
        Parameter('slip.beta', value=[beta]), Parameter('slip.alpha_equal', value=False),
        Parameter('slip.alpha', value=[alpha]), Parameter('noise.position_std', value=0.02),
        Parameter('noise.heading_std', value=0.005),
        Parameter('noise.articulation_std', value=0.002), Parameter('seed', value=4)])
    # Steer onto the paper's circle (radius 10 m): one command per estimate, the loop of
    # the lockstep chain with the MPC replaced by a proportional articulation servo.
    target = float(steady_articulation(0.1, alpha, beta, PARAMS))
    answered = set()

    def answer():
        if not probe.received['slip_estimate'] or not probe.received['joint_states']:
            return
        stamp = stamp_to_seconds(probe.received['slip_estimate'][-1].header.stamp)
        if stamp in answered:
            return
        joints = probe.at(stamp, 'joint_states')
        if not joints:
            return
        answered.add(stamp)
        gamma = joints[-1].position[0]
        u = float(np.clip((target - gamma) / 0.4, -0.5, 0.5))
        probe.pub['cmd_articulation'].publish(articulation_command(u, joints[-1].header.stamp,
                                                                   'articulation_joint'))

    steps = 100  # 20 s of driving
    assert spin_until(lambda: answer() or len(answered) >= steps, 60.0)
    stamps = [stamp_to_seconds(m.header.stamp) for m in probe.received['slip_estimate']]
    assert stamps == sorted(set(stamps)), 'one estimate per simulator stamp, in order'
    assert stamps[0] == pytest.approx(100.0)
    late = np.array([slip_of(m) for m in probe.received['slip_estimate'][-25:]])  # last 5 s
    print(f'\nbehind kinematic_sim, constant beta {beta}, alpha {alpha}: last 5 s '
          f'beta_hat {late[:, 0].mean():.4f} (max error {np.abs(late[:, 0] - beta).max():.4f}),'
          f' alpha_hat {late[:, 1].mean():.4f} (max error '
          f'{np.abs(late[:, 1] - alpha).max():.4f}) rad')
    assert np.max(np.abs(late[:, 0] - beta)) < 0.005
    assert np.max(np.abs(late[:, 1] - alpha)) < 0.005
    assert estimator.ekf.rejected['gate'] == 0
    assert sim.steps >= steps - 1


def test_converges_on_messages_from_the_core_plant(make, spin_until):
    _, probe = _lockstep(make, spin_until)
    vehicle = Vehicle(beta=0.04, alpha=0.04, seed=1)
    for k in range(75):  # 15 s at 5 Hz, one message pair after the other
        if k:
            vehicle.advance(0.2)
        sent = probe.send_pose(10.0 + 0.2 * k, *vehicle.measure())
        assert spin_until(lambda: len(probe.received['slip_estimate']) > k, 5.0)
        assert probe.received['slip_estimate'][-1].header.stamp == sent.header.stamp
        assert probe.received['slip_estimate'][-1].header.frame_id == 'base_link'
    late = np.array([slip_of(m) for m in probe.received['slip_estimate'][-15:]])
    assert np.max(np.abs(late - 0.04)) < 0.005
    assert spin_until(lambda: (probe.status('slip_estimator')
                               or (0, '', {}))[2].get('published') == '75', 3.0)
    level, message, values = probe.status('slip_estimator')
    assert level == DiagnosticStatus.OK and 'beta' in message
    assert float(values['beta']) == pytest.approx(
        slip_of(probe.received['slip_estimate'][-1])[0], abs=1e-5)
    assert 0.0 < float(values['std_beta']) < 0.005
    # The estimate carries the filter's covariance of [alpha, beta]; the other axes: -1.
    covariance = slip_covariance_of(probe.received['slip_estimate'][-1])
    assert math.sqrt(covariance[1, 1]) == pytest.approx(float(values['std_beta']), rel=1e-2)
    assert math.sqrt(covariance[0, 0]) == pytest.approx(float(values['std_alpha']), rel=1e-2)
    assert covariance[0, 1] == covariance[1, 0]
    unused = np.diag(np.reshape(probe.received['slip_estimate'][-1].twist.covariance, (6, 6)))[2:]
    assert list(unused) == [-1.0] * 4
    assert values['frozen'] == 'False'
    assert {'std_alpha', 'cov_alpha_beta', 'change_probability', 'nis'} <= set(values)


def test_the_filtered_pose_is_published_with_its_covariance_and_ignores_a_gated_fix(
        make, spin_until):
    estimator, probe = _lockstep(make, spin_until)
    vehicle = Vehicle(beta=0.03, alpha=0.03, seed=2, gamma=0.1)
    rate = 0.05
    for k in range(26):  # 5 s at 5 Hz on a slowly tightening turn; the last fix 0.8 m off
        if k:
            vehicle.advance(0.2, rate=rate)
        z = vehicle.measure()
        if k == 25:
            z[1] += 0.8
        sent = probe.send_pose(10.0 + 0.2 * k, *z, rate=rate)
        assert spin_until(lambda: len(probe.received['odometry/gated']) > k
                          and len(probe.received['odometry/filtered']) > k
                          and len(probe.received['slip_estimate']) > k, 5.0)
        pose, gated = probe.received['odometry/filtered'][-1], probe.received['odometry/gated'][-1]
        for each in (pose, gated):
            assert each.header.stamp == sent.header.stamp
            assert (each.header.frame_id, each.child_frame_id) == ('odom', 'base_link')
        if k == 24:
            # A fix the gate took: odometry/gated carries it, with its covariance R.
            assert estimator.last_estimate.accepted
            assert (gated.pose.pose.position.x, gated.pose.pose.position.y) == (z[0], z[1])
            assert gated.pose.covariance[0] == pytest.approx(0.02 ** 2)
            assert gated.pose.covariance[35] == pytest.approx(0.005 ** 2)
    estimate = estimator.last_estimate
    assert not estimate.accepted and estimate.reason.startswith('gate')
    covariance = np.array(pose.pose.covariance).reshape(6, 6)
    assert np.all(np.isfinite(covariance))
    planar = [0, 1, 5]
    np.testing.assert_allclose(covariance[np.ix_(planar, planar)],
                               estimate.state_covariance[:3, :3], rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(covariance) > 0.0)
    assert np.all(np.diag(covariance)[[2, 3, 4]] >= 1e3)  # z, roll, pitch: not estimated
    # The gated fix moved nothing: the pose is the prediction, near the truth.
    position = np.array((pose.pose.pose.position.x, pose.pose.pose.position.y))
    np.testing.assert_allclose(position, estimate.state[:2], atol=1e-12)
    assert np.linalg.norm(position - vehicle.state[:2]) < 0.05
    assert pose_yaw(pose.pose.pose) == pytest.approx(estimate.state[2], abs=1e-9)
    assert gated.pose == pose.pose  # the gated pose: the prediction too
    assert pose.twist.twist.linear.x == 2.0
    # Yaw rate of eq. 14, written out at the true state (alpha = beta: sin(gamma) in the
    # numerator), which the estimate is near.
    gamma = vehicle.state[3]
    truth = (2.0 * math.sin(gamma) + 0.8 * rate * math.cos(0.03)) / (
        0.6 * math.cos(gamma - 0.03) + 0.8 * math.cos(0.03))
    assert pose.twist.twist.angular.z == pytest.approx(truth, abs=0.01)
    assert pose.twist.twist.angular.z == estimator.last_pose.yaw_rate
    # The state again (a lockstep simulator nobody answered): the same poses again.
    probe.send_pose(10.0 + 0.2 * 25, *z, rate=rate)
    poses, gates = probe.received['odometry/filtered'], probe.received['odometry/gated']
    assert spin_until(lambda: len(poses) == 27 and len(gates) == 27, 5.0)
    assert poses[-1] == pose and gates[-1] == gated


def test_bad_input_is_dropped_and_counted(make, spin_until):
    vehicle = Vehicle(beta=0.02, alpha=0.02)
    estimator, probe = _first_estimate(make, spin_until, vehicle)
    # Each with its own stamp, so no complete pair is left for the sync to fire on.
    bad = [(1.2, 'odom', (math.nan, 0.0, 0.0, 0.0), {}),
           (1.25, 'joint_states', (0.4, 0.0, 0.0, 0.0), {'joint': 'steering'}),
           (1.3, 'joint_states', (0.4, 0.0, 0.0, 0.0), {'rate': math.inf})]
    for stamp, kind, z, kwargs in bad:
        before = estimator.diagnostics.rejected[kind]
        probe.send_pose(stamp, *z, **kwargs)
        assert spin_until(lambda: estimator.diagnostics.rejected[kind] > before, 5.0), kind
    vehicle.advance(0.4)
    probe.send_pose(1.4, *vehicle.measure())
    assert spin_until(lambda: len(probe.received['slip_estimate']) == 2, 5.0)
    probe.send_pose(0.6, *vehicle.measure())  # older than the last stamp
    assert spin_until(lambda: estimator.diagnostics.rejected['out_of_order'] >= 2, 5.0)
    # An outlier of 2 m is gated: rejected and counted, the predicted estimate still published.
    vehicle.advance(0.2)
    probe.send_pose(1.6, *vehicle.measure() + (0.0, 2.0, 0.0, 0.0))
    assert spin_until(lambda: len(probe.received['slip_estimate']) == 3, 5.0)
    assert estimator.diagnostics.rejected['gate'] == 1
    assert spin_until(lambda: 'rejected.gate' in (probe.status('slip_estimator')
                                                  or (0, '', {}))[2], 3.0)
    level, message, values = probe.status('slip_estimator')
    assert level == DiagnosticStatus.WARN and 'gate' in message
    assert {'rejected.odom', 'rejected.joint_states', 'rejected.out_of_order'} <= set(values)
    assert all(all(math.isfinite(v) for v in slip_of(m))
               for m in probe.received['slip_estimate'])


def test_a_burst_whose_streams_interleave_is_fused_whole(make, spin_until):
    # Between processes the odom of the next measurement can come before the joint_states of
    # this one: the estimator pairs the stamps over queue_size and fuses both measurements.
    vehicle = Vehicle(beta=0.02, alpha=0.02)
    estimator, probe = _first_estimate(make, spin_until, vehicle)
    burst = []
    for stamp in (1.02, 1.04):
        vehicle.advance(0.02)
        burst.append((stamp, vehicle.measure()))
    for stamp, z in burst:
        probe.send_pose(stamp, *z, parts=('odom',))
        assert spin_until(lambda: estimator._last_stamp.get('odom') == stamp, 5.0)
    for stamp, z in burst:
        probe.send_pose(stamp, *z, parts=('joint_states',))
        assert spin_until(lambda: estimator._last_stamp.get('joint_states') == stamp, 5.0)
    assert spin_until(lambda: estimator.published == 3, 5.0)
    assert estimator.last_estimate.stamp == pytest.approx(1.04)
    assert estimator.last_estimate.rejected.get('out_of_order', 0) == 0


def test_frozen_at_standstill_is_reported(make, spin_until):
    _, probe = _lockstep(make, spin_until)
    vehicle = Vehicle(beta=0.02, alpha=0.02)
    for k in range(3):
        probe.send_pose(0.2 * k, *vehicle.measure(), speed=0.0)
        assert spin_until(lambda: len(probe.received['slip_estimate']) > k, 5.0)
    assert len({slip_of(m) for m in probe.received['slip_estimate'][1:]}) == 1
    assert spin_until(lambda: (probe.status('slip_estimator')
                               or (0, '', {}))[2].get('frozen') == 'True', 3.0)
    level, message, _ = probe.status('slip_estimator')
    assert level == DiagnosticStatus.WARN and 'frozen' in message


def test_reset_service_reinitialises_the_filter(make, spin_until):
    estimator, probe = _lockstep(make, spin_until)
    vehicle = Vehicle(beta=0.05, alpha=0.05, seed=2)
    for k in range(40):
        if k:
            vehicle.advance(0.2)
        probe.send_pose(0.2 * k, *vehicle.measure())
        assert spin_until(lambda: len(probe.received['slip_estimate']) > k, 5.0)
    assert abs(slip_of(probe.received['slip_estimate'][-1])[0] - 0.05) < 0.01
    reset = probe.node.create_client(Trigger, 'slip_estimator/reset')
    assert spin_until(reset.service_is_ready, 5.0)
    future = reset.call_async(Trigger.Request())
    assert spin_until(future.done, 5.0)
    assert future.result().success and not estimator.ekf.initialised
    vehicle.advance(0.2)
    probe.send_pose(8.0, *vehicle.measure())
    assert spin_until(lambda: len(probe.received['slip_estimate']) == 41, 5.0)
    last = probe.received['slip_estimate'][-1]
    assert slip_of(last)[0] == 0.0 and slip_of(last)[1] == 0.0


@pytest.mark.parametrize('overrides, reason', [
    ([Parameter('position_std', value=-1.0)], 'position_std'),
    ([Parameter('gate_probability', value=2.0)], 'gate_probability'),
    ([Parameter('slip_model', value='equal')], 'slip_model'),
    ([Parameter('slip_model', value='tied'), Parameter('initial_alpha', value=0.01)],
     'initial_alpha'),
    ([Parameter('change_rate', value=30.0)], 'change_rate'),  # * change_interval 0.04 s > 1
    ([Parameter('heading_std', value='small')], 'heading_std'),
])
def test_invalid_parameters_are_refused_at_start(context, overrides, reason):
    with pytest.raises(ParameterError, match=reason):
        SlipEstimator(context=context, parameter_overrides=overrides)


def test_invalid_live_parameters_are_refused_valid_ones_applied(make):
    estimator = make(SlipEstimator)
    for parameter, reason in ((Parameter('slip_process_noise', value=-0.1),
                               'slip_process_noise'),
                              (Parameter('initial_alpha', value=0.02), None),
                              (Parameter('change_probability', value=math.nan),
                               'change_probability')):
        result = estimator.set_parameters([parameter])[0]
        if reason is None:
            assert result.successful
        else:
            assert not result.successful and reason in result.reason
    tied = estimator.set_parameters([Parameter('slip_model', value='tied')])[0]
    assert not tied.successful and 'initial_alpha' in tied.reason
    assert estimator.set_parameters_atomically([
        Parameter('slip_model', value='tied'),
        Parameter('initial_beta', value=0.02)]).successful
    assert estimator.ekf.settings.slip_model == 'tied'
    assert estimator.ekf.settings.initial_beta == 0.02
    assert estimator.set_parameters([Parameter('position_std', value=0.05)])[0].successful
    assert estimator.ekf.settings.position_std == 0.05
    assert estimator.set_parameters([Parameter('sync_tolerance', value=0.0)])[0].successful
    assert estimator._sync.tolerance == 0.0
    assert not estimator.set_parameters([Parameter('l_f', value=1.0)])[0].successful


def test_parameters_mirror_the_filter_settings_and_the_config_file(context):
    assert set(SETTINGS_FIELDS) == {spec.name for spec in FILTER_PARAMETERS}
    default = EkfSettings()
    for spec in FILTER_PARAMETERS:
        assert spec.default == getattr(default, spec.name), spec.name
    with open(CONFIG) as stream:
        tree = yaml.safe_load(stream)['slip_estimator']['ros__parameters']
    own = [spec for spec in PARAMETERS if spec.name not in SHARED_PARAMETERS]  # a scenario's
    assert tree == {spec.name: spec.default for spec in own}
    for spec in own:
        assert type(tree[spec.name]) is type(spec.default), spec.name
    node = SlipEstimator(context=context, cli_args=['--ros-args', '--params-file', CONFIG])
    try:
        assert node.ekf.settings == default
    finally:
        node.destroy_node()


def test_the_poses_of_a_stamp_go_out_before_its_slip_estimate(make, spin_until, monkeypatch):
    # tracking_error fires on the pose and in real time takes the newest estimate without
    # waiting for it: the pose first, not held up by the readers the estimate wakes.
    estimator, probe = _lockstep(make, spin_until)
    assert spin_until(lambda: estimator._pose_pub.get_subscription_count()
                      and estimator._gated_pub.get_subscription_count(), 5.0)
    order = []
    for name, publisher in (('odometry/filtered', estimator._pose_pub),
                            ('odometry/gated', estimator._gated_pub),
                            ('slip_estimate', estimator._estimate_pub)):
        monkeypatch.setattr(publisher, 'publish', lambda msg, name=name, publish=publisher.publish:
                            order.append(name) or publish(msg))
    probe.send_pose(1.0, 0.0, 0.0, 0.0)
    assert spin_until(lambda: estimator.published == 1
                      and len(probe.received['slip_estimate']) == 1, 5.0)
    assert order == ['odometry/filtered', 'odometry/gated', 'slip_estimate']
