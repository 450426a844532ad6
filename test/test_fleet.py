"""
Fleets and hosts: two vehicles in one DDS domain, and one loop split across two hosts.

Two vehicles: two full lockstep loops in one process and one domain, under the namespaces
``/lhd1`` and ``/lhd2`` (``-r __ns:=...``; the simulator's ``/clock`` remapped into the
namespace). Two hosts: two Linux network namespaces made by the test, joined by a veth pair
whose two addresses are the only non-loopback ones; discovery is limited to that link
(``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` plus ``ROS_STATIC_PEERS`` = the peer, UDP only so no
shared memory bypasses the link). The base station runs path_planner, tracking_error and
switching_mpc, the vehicle kinematic_sim and slip_estimator.
"""

import argparse
import json
import math
import os
from pathlib import Path
import random
import shutil
import subprocess
import sys
import time

from lhd_smpc.tools.processes import start_process, stop_process

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'paper_circle.yaml'
DURATION = 20.0   # simulated [s]
WINDOW = 10.0     # simulated time the observer on the base station watches [s]
BOUND = 0.2       # error_bounds[0] of config/paper_circle.yaml [m]


# ------------------------------------------------------------------------------ two vehicles
def _vehicle(namespace, overrides):
    """Return ``(context, loop, monitor)`` of one vehicle's loop under ``namespace``."""
    import rclpy
    from rclpy.parameter import Parameter
    from lhd_smpc.nodes.bringup import Loop
    from lhd_smpc.tools.soak import LoopMonitor
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(CONFIG), '-r', f'__ns:={namespace}',
                     '-r', f'/clock:={namespace}/clock'], context=context)
    monitor = LoopMonitor(history=True, context=context)
    parameters = {node: [Parameter(name, value=value) for name, value in values.items()]
                  for node, values in overrides.items()}
    try:
        loop = Loop(context, parameters, extra_nodes=(monitor,))
    except Exception:
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)
        raise
    monitor.params = loop.nodes['kinematic_sim'].sim.params
    monitor.set_path(loop.nodes['path_planner'].path)
    return context, loop, monitor


def test_two_vehicles_in_one_domain_under_two_namespaces_do_not_hear_each_other():
    import rclpy
    # The same stamps on both (lockstep from 0), different circles and slip: a message of one
    # reaching the other would throw its errors far beyond the bound.
    vehicles = {}
    try:
        vehicles['/lhd1'] = _vehicle('/lhd1', {})
        vehicles['/lhd2'] = _vehicle('/lhd2', {
            'path_planner': {'path.center': [11.0, 40.0]},
            'kinematic_sim': {'initial.y': 30.0, 'slip.type': 'constant', 'slip.beta': [0.05]}})
        deadline = time.monotonic() + 120.0
        while any(loop.sim_time < DURATION - 1e-9 for _, loop, _ in vehicles.values()):
            assert time.monotonic() < deadline, 'timed out'
            for _, loop, _ in vehicles.values():
                if loop.sim_time < DURATION - 1e-9:
                    loop.executor.spin_once(timeout_sec=0.005)
        for namespace, (_, loop, monitor) in vehicles.items():
            mpc, sim = loop.nodes['switching_mpc'], loop.nodes['kinematic_sim']
            assert mpc.get_fully_qualified_name() == f'{namespace}/switching_mpc'
            for topic in ('odom', 'cmd_articulation', 'tracking_error', 'clock'):
                assert mpc.count_publishers(f'{namespace}/{topic}') == 1, (namespace, topic)
            assert mpc.count_publishers('/odom') == 0 and mpc.count_publishers('/clock') == 0
            # One tracking_error per step, its own: none of the other vehicle's.
            assert sim.steps >= round(DURATION / 0.2)
            assert mpc.received['tracking_error'] <= sim.steps + 1, (
                namespace, mpc.received['tracking_error'], sim.steps)
            assert not monitor.violations
            after = [e_d for t, e_d, _ in monitor.samples if t > 10.0]
            assert len(after) >= 45 and max(abs(e_d) for e_d in after) < BOUND, namespace
        first, second = (loop.nodes['kinematic_sim'].sim.state for _, loop, _ in
                         vehicles.values())
        assert abs(first[1] - second[1]) > 20.0  # each on its own circle
    finally:
        for context, loop, monitor in vehicles.values():
            loop.destroy()
            monitor.destroy_node()
            rclpy.try_shutdown(context=context)


# --------------------------------------------------------------------------------- two hosts
def _ip(*args, check=True):
    return subprocess.run(['ip', *args], check=check, capture_output=True, text=True)


class Hosts:
    """Two network namespaces joined by a veth pair: ``base`` and ``vehicle``."""

    def __init__(self):
        tag = f'{os.getpid() % 10000}{random.randint(0, 99)}'
        self.names = {'base': f'lhdb{tag}', 'vehicle': f'lhdv{tag}'}
        self.addresses = {'base': '10.213.7.1', 'vehicle': '10.213.7.2'}
        self.processes = []
        self.made = []

    def make(self):
        """Create the namespaces and the link; raise ``CalledProcessError`` if refused."""
        for role, name in self.names.items():
            _ip('netns', 'add', name)
            self.made.append(name)
        base, vehicle = self.names['base'], self.names['vehicle']
        _ip('link', 'add', f've{base}', 'type', 'veth', 'peer', 'name', f've{vehicle}')
        for role, name in self.names.items():
            device = f've{name}'
            _ip('link', 'set', device, 'netns', name)
            _ip('-n', name, 'addr', 'add', f'{self.addresses[role]}/30', 'dev', device)
            _ip('-n', name, 'link', 'set', 'lo', 'up')
            _ip('-n', name, 'link', 'set', device, 'up')
            _ip('-n', name, 'route', 'add', '224.0.0.0/4', 'dev', device)  # discovery multicast

    def interfaces(self, role):
        """Return the interface names of ``role``'s namespace."""
        links = _ip('-n', self.names[role], '-o', 'link', 'show').stdout.splitlines()
        return [line.split(':')[1].strip().split('@')[0] for line in links]

    def run(self, role, argv, env):
        """Start ``argv`` on host ``role`` in a process group of its own."""
        peer = self.addresses['vehicle' if role == 'base' else 'base']
        env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', ROS_STATIC_PEERS=peer,
                   FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
        process = start_process(['ip', 'netns', 'exec', self.names[role], *argv], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.processes.append(process)
        return process

    def clean(self):
        """End every process group, then delete the namespaces (the veth pair goes too)."""
        for process in self.processes:
            stop_process(process)
        for name in self.made:
            _ip('netns', 'del', name, check=False)
        self.made = []
        _ip('link', 'del', f've{self.names["base"]}', check=False)  # if it never moved


def _hosts():
    """Return made :class:`Hosts`, or skip saying why they cannot be made."""
    if os.geteuid() != 0:
        import pytest
        pytest.skip('network namespaces need root (ip netns add)')
    if shutil.which('ip') is None:
        import pytest
        pytest.skip('no ip command (iproute2) to make network namespaces')
    hosts = Hosts()
    try:
        hosts.make()
    except subprocess.CalledProcessError as error:
        hosts.clean()
        import pytest
        pytest.skip(f'cannot make network namespaces: {error.stderr.strip()}')
    return hosts


def test_the_loop_split_across_two_hosts_runs_over_their_link_only():
    hosts = _hosts()
    try:
        for role in ('base', 'vehicle'):
            assert sorted(hosts.interfaces(role)) == sorted(['lo', f've{hosts.names[role]}'])
        env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 100)),
                   PYTHONPATH=os.pathsep.join([str(ROOT)] + [
                       p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
        params = ['--ros-args', '--params-file', str(CONFIG)]
        for role, node in (('base', 'path_planner'), ('base', 'tracking_error'),
                           ('base', 'switching_mpc'), ('vehicle', 'slip_estimator'),
                           ('vehicle', 'kinematic_sim')):
            hosts.run(role, [sys.executable, '-m', f'lhd_smpc.nodes.{node}', *params], env)
        observer = hosts.run('base', [sys.executable, __file__, '--observe', '--window',
                                      str(WINDOW)], env)
        output, _ = observer.communicate(timeout=150.0)
        lines = [line for line in output.splitlines() if line.startswith('{')]
        assert observer.returncode == 0 and lines, output
        seen = json.loads(lines[-1])
        # The vehicle's states came over the link, each answered from the base station (which
        # waits for the state's slip estimate from the vehicle): over the observed window.
        # (The observer is not in the loop: a KEEP_LAST 1 writer may replace a sample before it
        # got there, so two may be missing.)
        assert seen['states'] >= round((WINDOW - 1.0) / 0.2), seen
        assert seen['last_stamp'] >= 2 * WINDOW, seen
        assert seen['commands'] >= seen['states'] - 2 and seen['finite'], seen
        assert seen['estimates'] >= seen['states'] - 2, seen
        assert seen['max_e_d_after_10s'] < BOUND, seen
    finally:
        hosts.clean()
    assert not any(name in _ip('netns', 'list').stdout for name in hosts.names.values())


def observe(window):
    """
    Run on the base station: watch ``window`` seconds of simulated time of the running loop.

    It joins whenever discovery lets it, and counts the states (the vehicle's ground truth),
    the commands and the slip estimates stamped within the window it saw, up to at least
    ``2 window`` (the first ``window`` seconds are the start transient).
    """
    import rclpy
    from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
    from lhd_smpc.nodes.conversions import stamp_to_seconds
    from lhd_smpc.nodes.qos import sensor_qos
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('fleet_observer')
    stamps, commands, estimates, errors = set(), {}, set(), []
    node.create_subscription(Odometry, 'ground_truth/odom',
                             lambda m: stamps.add(stamp_to_seconds(m.header.stamp)),
                             sensor_qos(depth=100))
    node.create_subscription(
        JointState, 'cmd_articulation',
        lambda m: commands.setdefault(stamp_to_seconds(m.header.stamp), m.velocity[0]), 100)
    node.create_subscription(TwistWithCovarianceStamped, 'slip_estimate',
                             lambda m: estimates.add(stamp_to_seconds(m.header.stamp)), 100)
    node.create_subscription(Vector3Stamped, 'tracking_error',
                             lambda m: errors.append((stamp_to_seconds(m.header.stamp),
                                                      m.vector.x)), 100)

    topics = ('ground_truth/odom', 'cmd_articulation', 'slip_estimate', 'tracking_error')
    matched = []  # wall time when every subscription had found its publisher [s]
    begin = []    # the newest state a wall-clock second after that

    def done():
        return begin and max(stamps) - begin[0] >= window and max(stamps) >= 2 * window
    deadline = time.monotonic() + 120.0
    try:
        while time.monotonic() < deadline and not done():
            rclpy.spin_once(node, timeout_sec=0.05)
            if not matched and all(node.count_publishers(t) for t in topics):
                matched.append(time.monotonic())
            if matched and not begin and stamps and time.monotonic() >= matched[0] + 1.0:
                begin.append(max(stamps))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    # From a second of wall time after every subscription found its publisher (the lockstep
    # loop runs many times faster than real time: a second of its own time is no time to match
    # in) to the last state (not answered yet when the observer stops).
    start, last = (begin[0], max(stamps)) if begin else (math.inf, -math.inf)
    answered = [u for t, u in commands.items() if start <= t < last]
    late = [abs(e_d) for t, e_d in errors if t > window]
    print(json.dumps({'last_stamp': last,
                      'states': len([t for t in stamps if start <= t < last]),
                      'commands': len(answered),
                      'finite': all(math.isfinite(u) for u in answered),
                      'estimates': len([t for t in estimates if start <= t < last]),
                      'max_e_d_after_10s': max(late, default=math.inf)}), flush=True)


if __name__ == '__main__':
    parser = argparse.ArgumentParser()
    parser.add_argument('--observe', action='store_true')
    parser.add_argument('--window', type=float, default=WINDOW)
    options = parser.parse_args()
    if options.observe:
        observe(options.window)
