"""
Faults: a node of the lockstep loop restarted mid-run (switching_mpc, slip_estimator).

The five real nodes run in lockstep over DDS (``bringup.Loop``, ``config/paper_circle.yaml``);
a node is destroyed at the worst moment of a step and a new one created in the same context.
The loop must go on by itself: the simulated time advances again, every command is finite and
within the rate bound, and the true lateral error stays within the MPC's bound afterwards.
"""

import math

from lhd_smpc.nodes.bringup import config_path, Loop
from lhd_smpc.nodes.slip_estimator import SlipEstimator
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from lhd_smpc.tools import spinning
from lhd_smpc.tools.soak import LoopMonitor
import pytest
import rclpy

BOUND = 0.2        # error_bounds[0] of config/paper_circle.yaml [m]
AFTER = 30.0       # simulated time driven after the restart [s]


@pytest.fixture
def loop():
    """Give the paper-circle loop with a ground-truth monitor, in a context of its own."""
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(config_path('paper_circle.yaml'))],
               context=context)
    monitor = LoopMonitor(history=True, context=context)
    the_loop = None
    try:
        the_loop = Loop(context, extra_nodes=(monitor,))
        monitor.params = the_loop.nodes['kinematic_sim'].sim.params
        monitor.set_path(the_loop.nodes['path_planner'].path)
        yield the_loop, monitor
    finally:
        if the_loop is not None:
            the_loop.destroy()
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)


def _spin_until(loop, predicate, timeout=5.0):
    """Spin the loop's executor until ``predicate()`` holds; fail after ``timeout`` [s]."""
    assert spinning.spin_until(loop.executor, predicate, timeout), 'timed out'


def _restart(loop, name, node_type):
    """Destroy the loop's node ``name`` and create a new one in the same context."""
    old = loop.nodes[name]
    loop.executor.remove_node(old)
    old.destroy_node()
    new = node_type(context=loop.context)
    loop.nodes[name] = new
    loop.executor.add_node(new)
    return new


def _check_recovered(loop, monitor, restart_time):
    """Drive on ``AFTER`` seconds and check that the loop recovered by itself."""
    states = monitor.states
    loop.run(duration=restart_time + AFTER, laps=0.0, wall_timeout=30.0)
    assert loop.sim_time >= restart_time + AFTER - 1e-6
    # One state per control period after the restart, each answered by a command.
    assert monitor.states - states >= round(AFTER / 0.2) - 1
    assert not monitor.violations                     # finite, within rate and gamma bounds
    after = [e_d for t, e_d, _ in monitor.samples if t > restart_time]
    assert len(after) >= round(AFTER / 0.2) - 1
    assert all(math.isfinite(e_d) for e_d in after)
    assert max(abs(e_d) for e_d in after) < BOUND
    assert all(level < 2 for level in monitor.worst.values()), monitor.errors


def test_restarted_mpc_after_its_tracking_error_was_sent_gets_it_again_by_stamp(loop):
    loop, monitor = loop
    loop.run(duration=20.0, laps=0.0, wall_timeout=30.0)
    tracking = loop.nodes['tracking_error']
    published = tracking.published
    # The worst moment: tracking_error has answered the state, the MPC has not read it yet. When
    # the simulator re-publishes that state, tracking_error (which answered its stamp) and the
    # estimator send their answers again, and the new MPC answers it.
    _spin_until(loop, lambda: tracking.published > published)
    restart_time = loop.sim_time
    mpc = _restart(loop, 'switching_mpc', SwitchingMpc)
    _check_recovered(loop, monitor, restart_time)
    assert tracking.resent >= 1        # the missed tracking_error, sent again for its stamp
    assert mpc.period_mismatches == 0
    assert mpc.commands >= round(AFTER / 0.2)
    assert mpc.last_result is not None and mpc.last_result.mode in (1, 2, 3)


@pytest.mark.parametrize('moment', ['state_sent', 'estimate_sent'])
def test_restarted_slip_estimator_rejoins_the_loop(loop, moment):
    loop, monitor = loop
    loop.run(duration=20.0, laps=0.0, wall_timeout=30.0)
    estimator = loop.nodes['slip_estimator']
    if moment == 'estimate_sent':
        published = estimator.published
        _spin_until(loop, lambda: estimator.published > published)
    # 'state_sent': the simulator has just published the state the estimator will never read.
    restart_time = loop.sim_time
    fresh = _restart(loop, 'slip_estimator', SlipEstimator)
    _check_recovered(loop, monitor, restart_time)
    assert fresh.published >= round(AFTER / 0.2) - 1
    assert fresh.last_estimate is not None and abs(fresh.last_estimate.beta - 0.01) < 0.01
    # The simulator's resend was enough: the state was answered as a regular step.
    assert loop.nodes['switching_mpc'].period_mismatches == 0
