"""
Managed nodes: every node is a lifecycle node, driven through the standard services.

``ros2 lifecycle get/set`` and ``ros2 service list`` call ``/<node>/get_state``,
``/<node>/change_state`` and the graph; these tests call the same with rclpy clients.
"""

import gc
import os
from pathlib import Path
import subprocess
import sys
import time

from lhd_smpc.nodes.kinematic_sim import KinematicSim
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.slip_estimator import SlipEstimator
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from lhd_smpc.nodes.tracking_error import TrackingError
from lhd_smpc.tools.processes import start_process, stop_process
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

ROOT = Path(__file__).resolve().parents[1]
NODES = {'path_planner': PathPlanner, 'tracking_error': TrackingError,
         'slip_estimator': SlipEstimator, 'switching_mpc': SwitchingMpc,
         'kinematic_sim': KinematicSim}


class Manager:
    """What ``ros2 lifecycle`` does: clients of a node's get_state and change_state."""

    def __init__(self, context, executor, spin_until):
        self.node = Node('lifecycle_probe', context=context)
        executor.add_node(self.node)
        self.executor = executor
        self.spin_until = spin_until
        self.commands = []
        self.clients = {}  # service name -> client, kept: its matching is done once
        self.node.create_subscription(JointState, 'cmd_articulation', self.commands.append, 10)

    def _call(self, service_type, name, request, timeout=10.0, tries=1):
        if name not in self.clients:
            self.clients[name] = self.node.create_client(service_type, name)
        client = self.clients[name]
        assert self.spin_until(client.service_is_ready, timeout), f'{name}: no service'
        for _ in range(tries):
            future = client.call_async(request)
            if self.spin_until(future.done, timeout / tries):
                return future.result()
            # A request can go out before the server's response path is matched: again.
            client.remove_pending_request(future)
        raise AssertionError(f'{name}: no answer')

    def get(self, node):
        """Return the label of ``node``'s state (``ros2 lifecycle get``)."""
        return self._call(GetState, f'/{node}/get_state', GetState.Request(),
                          tries=5).current_state.label

    def change(self, node, transition_id):
        """Request a transition (``ros2 lifecycle set``); return whether it succeeded."""
        self.get(node)  # the service answers: this client's response path is matched
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return self._call(ChangeState, f'/{node}/change_state', request).success

    def services(self):
        """Return ``{name: [types]}`` of the graph (``ros2 service list -t``)."""
        return dict(self.node.get_service_names_and_types())

    def destroy(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()


@pytest.fixture
def manager(context, executor, spin_until):
    probe = Manager(context, executor, spin_until)
    try:
        yield probe
    finally:
        probe.destroy()


def test_switching_mpc_run_plainly_is_active_and_a_deactivate_makes_it_inactive_and_silent(
        manager, spin_until):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    # As `ros2 run lhd_smpc switching_mpc`: no parameter but the trigger (no input, no timer:
    # nothing is commanded until a state comes, so the deactivation's 0.0 is the only one).
    process = start_process(
        [sys.executable, '-m', 'lhd_smpc.nodes.switching_mpc', '--ros-args', '-p',
         'trigger:=input'], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True)
    try:
        assert manager.get('switching_mpc') == 'active'
        assert spin_until(lambda: manager.node.count_publishers('cmd_articulation') == 1, 10.0)
        assert manager.change('switching_mpc', Transition.TRANSITION_DEACTIVATE)
        assert manager.get('switching_mpc') == 'inactive'
        assert spin_until(lambda: manager.commands, 5.0), 'no 0.0 at the deactivation'
        assert [m.velocity[0] for m in manager.commands] == [0.0]
        assert not spin_until(lambda: len(manager.commands) > 1, 1.0), 'not silent'
        assert manager.change('switching_mpc', Transition.TRANSITION_ACTIVATE)
        assert manager.get('switching_mpc') == 'active'
    finally:
        stop_process(process)
    assert process.returncode == 0, process.stderr.read()


def test_a_deactivated_timer_mpc_commands_zero_once_then_nothing(context, executor,
                                                                 spin_until):
    node = SwitchingMpc(context=context, parameter_overrides=[
        Parameter('trigger', value='timer'), Parameter('control_period', value=0.05)])
    executor.add_node(node)
    try:
        # No input: the timer commands 0.0 every period while active.
        assert spin_until(lambda: node.commands >= 3)
        node.trigger_deactivate()
        commands = node.commands
        deadline = time.monotonic() + 0.5  # ten control periods
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert node.commands == commands and node.last_command == 0.0
        assert not node._command_pub.is_activated
        assert node.diagnostics.message.startswith('inactive')
    finally:
        executor.remove_node(node)
        node.destroy_node()


def test_every_node_is_managed_and_the_estimator_lists_its_reset_service(
        context, executor, manager):
    nodes = []
    try:
        for name, node_type in NODES.items():
            nodes.append(node_type(context=context, parameter_overrides=[
                Parameter('autostart', value=False)]))
            executor.add_node(nodes[-1])
        for name in NODES:
            assert manager.get(name) == 'unconfigured', name
            assert manager.change(name, Transition.TRANSITION_CONFIGURE), name
            assert manager.get(name) == 'inactive', name
            assert manager.change(name, Transition.TRANSITION_ACTIVATE), name
            assert manager.get(name) == 'active', name
        services = manager.services()
        assert services['/slip_estimator/reset'] == ['std_srvs/srv/Trigger']
        for name in NODES:
            assert services[f'/{name}/change_state'] == ['lifecycle_msgs/srv/ChangeState']
        assert all(node.active for node in nodes)
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


def test_autostart_brings_a_node_up_active(context, executor, manager):
    node = TrackingError(context=context)
    executor.add_node(node)
    try:
        assert node.active and manager.get('tracking_error') == 'active'
    finally:
        executor.remove_node(node)
        node.destroy_node()


@pytest.mark.parametrize('name', NODES)
def test_a_destroyed_node_leaves_the_graph_without_waiting_for_the_garbage_collector(
        context, spin_until, manager, name):
    # rclpy's LifecycleNode leaves its state machine (which holds the node's handle) to the
    # cycle collector: a node destroyed but not collected keeps its participant, its threads and
    # its discovery traffic. With the collector off, the graph shows whether it really went.
    gc.collect()
    gc.disable()
    try:
        node = NODES[name](context=context)
        assert spin_until(lambda: name in manager.node.get_node_names())
        node.destroy_node()
        del node
        assert spin_until(lambda: name not in manager.node.get_node_names()), \
            f'{name} is still in the graph after destroy_node()'
    finally:
        gc.enable()
