"""
Faults: a path tighter than the articulation limit allows, then a feasible one.

The five real nodes in lockstep over DDS (``bringup.Loop``). The tightest turn of the vehicle
(gamma_max = 0.785 rad, l_f = 0.6 m, l_r = 0.8 m) has radius ``R_min = 1.73 m``. The controller
must saturate cleanly (articulation within its bounds, commands finite and within the rate
bound), say so (``/diagnostics``: ``saturated``, WARN; a WARN log on ``/rosout``), and not wind
up: once the path is feasible again the lateral error returns within the bound in bounded time.
"""

import math
import time

from lhd_smpc.nodes.bringup import config_path, Loop
from lhd_smpc.tools.soak import LoopMonitor
from lhd_smpc.vehicle import steady_state_curvature, VehicleParams
import numpy as np
from rcl_interfaces.msg import Log
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

BOUND = 0.2          # error_bounds[0]: the displacement bound [m]
RECOVERY = 8.0       # the error must be back within the bound this long after the tight part [s]
PARAMS = VehicleParams()
R_MIN = 1.0 / float(steady_state_curvature(PARAMS.gamma_max, 0.0, 0.0, PARAMS))


def _hairpin(radius, leg=20.0, back=50.0):
    """
    Return the flat waypoints of a straight, a U-turn of ``radius``, a straight back.

    The straight back is longer than the run drives (30 s at 2 m/s): past the end of the path
    the controller commands 0 (goal reached), which is not what this test is about.
    """
    points = [(x, 0.0) for x in np.arange(0.0, leg, 1.0)]
    points += [(leg + radius * math.cos(a), radius + radius * math.sin(a))
               for a in np.linspace(-math.pi / 2, math.pi / 2, 9)]
    points += [(x, 2.0 * radius) for x in np.arange(leg - 1.0, leg - back, -1.0)]
    return [float(value) for point in points for value in point]


class RosoutListener(Node):
    """
    Collect the ``/rosout`` records of one logger.

    Transient local, as rcl publishes ``/rosout`` (depth 1000, 10 s lifespan): a record logged
    before the listener discovered the node's publisher (a busy machine) still arrives.
    """

    def __init__(self, logger, **kwargs):
        super().__init__('rosout_listener', **kwargs)
        self.records = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(Log, '/rosout', lambda msg: self.records.append(msg)
                                 if msg.name == logger else None, qos)


def _run(overrides, steps):
    """
    Run the loop with ``overrides`` through ``steps`` (``[(end time, action)]``).

    ``action(loop)`` runs when the simulated time reaches ``end time`` (``None``: nothing).
    Return ``(monitor, listener, mpc counters)``.
    """
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(config_path('paper_circle.yaml'))],
               context=context)
    monitor = LoopMonitor(history=True, context=context)
    listener = RosoutListener('switching_mpc', context=context)
    loop = None
    try:
        loop = Loop(context, overrides, extra_nodes=(monitor, listener))
        monitor.params = loop.nodes['kinematic_sim'].sim.params
        monitor.set_path(loop.nodes['path_planner'].path)
        for end, action in steps:
            loop.run(duration=end, laps=0.0, wall_timeout=60.0)
            if action is not None:
                action(loop, monitor)
        deadline = time.monotonic() + 0.2       # the rosout and diagnostics still in flight
        while time.monotonic() < deadline:
            loop.executor.spin_once(timeout_sec=0.05)
        mpc = loop.nodes['switching_mpc']
        return monitor, listener, mpc.saturated_steps
    finally:
        if loop is not None:
            loop.destroy()
        monitor.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown(context=context)


def _start_at_origin(slip=0.02):
    return [Parameter('initial.x', value=0.0), Parameter('initial.y', value=0.0),
            Parameter('initial.yaw', value=0.0), Parameter('slip.type', value='piecewise_time'),
            Parameter('slip.times', value=[0.0]), Parameter('slip.beta', value=[slip])]


def _check_clean_saturation(monitor, listener, saturated_steps):
    """Bounds held, and the saturation was reported on /diagnostics and /rosout."""
    assert not monitor.violations                   # finite u, |u| <= u_max, gamma in bounds
    assert monitor.max_abs_command <= PARAMS.gamma_rate_max + 1e-9
    assert monitor.max_abs_gamma <= PARAMS.gamma_max + 1e-9
    assert monitor.max_abs_gamma > PARAMS.gamma_max - 1e-3     # it did reach the bound
    assert saturated_steps >= 5
    reports = [(level, message, values) for name, level, message, values in monitor.statuses
               if name == 'switching_mpc']
    assert any(level == 1 and 'saturated' in message and values.get('saturated') == 'True'
               and 'articulation' in values.get('saturation', '')
               for level, message, values in reports)
    assert any(record.level == Log.WARN and 'saturated' in record.msg
               for record in listener.records)
    assert all(level < 2 for level in monitor.worst.values()), monitor.errors


def test_hairpin_tighter_than_the_turning_radius_saturates_and_recovers():
    radius = 1.2
    assert radius < R_MIN
    overrides = {'path_planner': [Parameter('path.type', value='waypoints'),
                                  Parameter('path.waypoints', value=_hairpin(radius)),
                                  Parameter('path.closed', value=False)],
                 'kinematic_sim': _start_at_origin()}
    monitor, listener, saturated_steps = _run(overrides, [(30.0, None)])
    _check_clean_saturation(monitor, listener, saturated_steps)
    t, e_d, gamma = (np.array(column) for column in zip(*monitor.samples))
    at_bound = t[np.abs(gamma) >= PARAMS.gamma_max - 1e-3]
    assert at_bound.size and 8.0 < at_bound[0] and at_bound[-1] < 16.0   # in the U-turn only
    assert np.abs(e_d[t < at_bound[0] - 3.0]).max() < BOUND   # the straight before: tracked
    assert np.abs(e_d).max() > BOUND                          # the U-turn: cannot be tracked
    after = t > at_bound[-1] + RECOVERY
    assert after.sum() > 20 and np.abs(e_d[after]).max() < BOUND


def test_long_saturation_on_a_too_tight_circle_does_not_wind_up():
    tight, relaxed = 1.2, 2.5
    assert tight < R_MIN < relaxed
    overrides = {'path_planner': [Parameter('path.type', value='circle'),
                                  Parameter('path.center', value=[0.0, tight]),
                                  Parameter('path.radius', value=tight),
                                  Parameter('path.start_angle', value=-math.pi / 2)],
                 'kinematic_sim': _start_at_origin()}
    switched = {}

    def relax(loop, monitor):
        planner = loop.nodes['path_planner']
        result = planner.set_parameters([Parameter('path.radius', value=relaxed)])[0]
        assert result.successful, result.reason
        monitor.set_path(planner.path)
        switched['t'] = loop.sim_time

    monitor, listener, saturated_steps = _run(overrides, [(20.0, relax), (45.0, None)])
    _check_clean_saturation(monitor, listener, saturated_steps)
    t, e_d, gamma = (np.array(column) for column in zip(*monitor.samples))
    tight_part = (t > 5.0) & (t <= switched['t'])
    # 15 s of a path the vehicle cannot follow: on the articulation bound (up to the encoder
    # noise the controller sees), off the path.
    assert np.mean(np.abs(gamma[tight_part]) >= PARAMS.gamma_max - 0.01) > 0.9
    assert np.mean(np.abs(e_d[tight_part])) > 2.0 * BOUND
    after = t > switched['t'] + RECOVERY
    assert after.sum() > 50 and np.abs(e_d[after]).max() < BOUND
