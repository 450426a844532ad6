"""
The deployed mode on the honest plant: 50 Hz odometry, the wall clock, ``realtime.yaml``.

The five real nodes in one process (``bringup.Loop``) with ``realtime.yaml``: kinematic_sim on
its 50 Hz timer with the hydraulic actuator of ``realism_actuator.yaml`` (lag 0.3 s after a
0.1 s dead time, the controller told), switching_mpc on the deployed ``trigger: event`` (and on
``trigger: timer``). The MPC must predict through the dead time and the age of each measurement
from the stamps (``compensated_s``), report the identified actuator, and track the paper circle;
with ``trigger: event`` it answers one control instant per ``control_period`` (the odometry is
five times faster), and when the inputs stop its watchdog commands on, 0.0 with an ERROR once
they are stale. No command is ever non-finite.
"""

import math

from lhd_smpc.nodes.bringup import config_path, Loop
from lhd_smpc.nodes.conversions import stamp_to_seconds
from lhd_smpc.nodes.qos import LATEST_QOS
from lhd_smpc.tools import spinning
from lhd_smpc.tools.soak import LoopMonitor
import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

DURATION = 16.0   # [s] of wall-clock time
SETTLE = 6.0      # [s] before the errors count
FILES = ('paper_circle.yaml', 'realtime.yaml', 'realism_actuator.yaml')


def _loop(context, trigger, extra_nodes):
    overrides = {'switching_mpc': [Parameter('trigger', value=trigger)]} \
        if trigger != 'event' else {}
    return Loop(context, overrides, extra_nodes=extra_nodes)


def _context():
    context = rclpy.Context()
    rclpy.init(args=['--ros-args'] + [arg for name in FILES
                                      for arg in ('--params-file', str(config_path(name)))],
               context=context)
    return context


@pytest.mark.parametrize('trigger', ['event', 'timer'])
def test_deployed_mpc_tracks_the_hydraulic_actuator_on_the_wall_clock(trigger):
    context = _context()
    monitor = LoopMonitor(history=True, context=context)
    loop = None
    try:
        loop = _loop(context, trigger, (monitor,))
        sim = loop.nodes['kinematic_sim']
        mpc = loop.nodes['switching_mpc']
        assert not sim.lockstep and mpc._params['trigger'] == trigger
        assert sim.sim.actuator is not None
        monitor.params = sim.sim.params
        monitor.set_path(loop.nodes['path_planner'].path)
        loop.run(duration=DURATION, laps=0.0, wall_timeout=4.0 * DURATION)
        samples = np.array(monitor.samples)
        t = samples[:, 0] - samples[0, 0]
        e_d = samples[t >= SETTLE, 1]
        assert e_d.size > 100, 'odometry must keep coming at 50 Hz'
        rms = float(np.sqrt(np.mean(e_d ** 2)))
        assert rms < 0.06, f'RMS e_d {rms:.3f} m on the wall clock'
        assert float(np.max(np.abs(e_d))) < 0.2
        assert not monitor.violations, monitor.violations
        values = mpc.diagnostics.values
        # Predicted over the dead time in use (identified, by default) plus a measured age:
        # from the stamps, not assumed.
        controller = mpc.controller
        assert controller.mpc_settings.actuator_delay > 0.05
        assert controller.compensated > controller.mpc_settings.actuator_delay
        assert math.isfinite(float(values['identified_time_constant_s']))
    finally:
        if loop is not None:
            loop.destroy()
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)


def test_deployed_event_trigger_answers_one_instant_per_period_and_commands_zero_on_silence():
    context = _context()
    monitor = LoopMonitor(history=True, context=context)
    listener = Node('command_listener', context=context)
    stamps = []
    listener.create_subscription(JointState, 'cmd_articulation',
                                 lambda msg: stamps.append(stamp_to_seconds(msg.header.stamp)),
                                 LATEST_QOS)
    loop = None
    try:
        loop = _loop(context, 'event', (monitor, listener))
        mpc = loop.nodes['switching_mpc']
        period = mpc._params['control_period']
        loop.run(duration=8.0, laps=0.0, wall_timeout=32.0)
        # The commands answer control instants: odometry stamps one control_period apart (the
        # odometry comes every period / 10), each answered once.
        answered = np.array([s for s in stamps if s > stamps[0] + 1.0])
        assert answered.size > 20
        gaps = np.diff(answered)
        assert np.all(gaps > period - 0.011), gaps.min()
        assert np.median(gaps) == pytest.approx(period, abs=0.011)
        assert mpc.instants.skipped > 5 * answered.size
        assert not monitor.violations, monitor.violations  # finite and within the rate bound
        # The simulator stops: no input comes. The watchdog commands on (the vehicle's
        # watchdog fed), then 0.0 with an ERROR once the inputs are older than input_timeout.
        loop.executor.remove_node(loop.nodes['kinematic_sim'])
        count = mpc.commands
        assert spinning.spin_until(loop.executor, lambda: mpc.commands >= count + 3, 5.0)
        assert spinning.spin_until(loop.executor, lambda: mpc.last_command == 0.0 and mpc.stale
                                   and mpc.diagnostics.level == 'ERROR', 10.0)
        assert 'stale input' in mpc.diagnostics.message
        held = mpc.commands
        assert spinning.spin_until(loop.executor, lambda: mpc.commands >= held + 3, 5.0)
        assert mpc.last_command == 0.0
        assert all(math.isfinite(u) for _, u in monitor.commands)
    finally:
        if loop is not None:
            loop.destroy()
        listener.destroy_node()
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)
