"""
Latency of the deployed loop (one process per node, real time): odometry stamp to command.

The five nodes run as five processes (``python -m lhd_smpc.nodes.<node> --ros-args
--params-file config/paper_circle.yaml --params-file config/realtime.yaml``: the simulator on
its 50 Hz timer, every node on the wall clock), each in a process group of its own that ends
with the run (SIGINT, then SIGKILL), on a ROS_DOMAIN_ID of its own per run. A probe node in
this process takes ``cmd_articulation`` (stamped with the odometry stamp of the
``tracking_error`` it answers) and every message of the chain before it (``odom``,
``odometry/filtered``, ``tracking_error``). The latency of a command is its DDS reception
timestamp in the probe's process minus its stamp (the instant it reached another process, not
when the probe got round to it; that is printed too). The DDS source timestamp of each message
(when its node published it) minus the odometry stamp it carries times every stage of the
chain: the table "where the time goes". Each node runs traced
(:mod:`lhd_smpc.tools.benchmarks.tracing`: its callbacks and ``publish`` calls timed in its own
process, its code unchanged), which splits the time of a node into the hop (its input's
``publish`` to its callback: serialisation, DDS, the executor's wake-up) and its compute (the
callback to its output's ``publish``); a bare rclpy ping-pong between two processes before the
runs is the floor of one hop. The processes end in the reverse order of their start, the
simulator first: stopped last, it would report its controller's silence as a watchdog ERROR.
With:

- ``trigger: timer``: the MPC runs every T_s on the newest inputs, so the age of the odometry
  it takes is part of the latency (up to one odometry period, 20 ms at 50 Hz, by the phase of
  the timer against the samples);
- ``trigger: input`` (lockstep: ``switching_mpc`` answers each new ``tracking_error`` stamp at
  least T_s after the last, that stamp as now): the pipeline alone (simulator publication,
  slip_estimator, tracking_error, switching_mpc and every DDS hop);
- ``trigger: event`` (realtime.yaml as deployed): fired as ``input`` is, the node clock as now,
  with the watchdog of :mod:`lhd_smpc.nodes.triggers`.

Each trigger is set by one more parameter file after realtime.yaml: a ``-p trigger:=input`` on
the command line loses against realtime.yaml's node block (an earlier version of this
benchmark measured the timer twice that way).

Each trigger runs with the EventsExecutor and with rclpy's SingleThreadedExecutor as the
reference (``LHD_SMPC_EXECUTOR``), one after the other. A run takes a domain only when the
probe hears no other node on it for ``DISCOVERY`` seconds (else the next one): another chain or
test on the domain publishes the same topics, a second source of every stamp. Target: p99 <=
5 ms. Run it as ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=<random>
PYTHONPATH=. .venv/bin/python -m lhd_smpc.tools.benchmarks latency``.
"""

import os
import subprocess
import sys
import tempfile
import time

from geometry_msgs.msg import Vector3Stamped
from lhd_smpc.nodes.bringup import config_path
from lhd_smpc.nodes.qos import sensor_qos
from lhd_smpc.nodes.runner import EXECUTOR_VARIABLE, EXECUTORS
from lhd_smpc.tools.benchmarks.loop import check_isolation, percentile_row
from lhd_smpc.tools.benchmarks.tracing import load, node_stages, Ping, ping_pong
from lhd_smpc.tools.processes import start_process, stop_process
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

NODES = ('path_planner', 'slip_estimator', 'tracking_error', 'switching_mpc', 'kinematic_sim')
TRIGGERS = ('timer', 'input', 'event')
WARMUP = 5.0     # [s] of commands left out (discovery, the first path)
MEASURE = 20.0   # [s] of commands measured
TARGET_P99 = 5e-3
DISCOVERY = 2.0  # [s] the probe listens for other nodes on a domain before it takes it
DOMAIN_TRIES = 10


# The stages of the chain, in order: each is timed when its node published the message of an
# odometry stamp (the DDS source timestamp), relative to that stamp.
STAGES = (('odom', 'kinematic_sim publishes odom'),
          ('odometry/filtered', 'slip_estimator publishes odometry/filtered'),
          ('tracking_error', 'tracking_error publishes tracking_error'),
          ('cmd_articulation', 'switching_mpc publishes cmd_articulation'))

# Each node of the chain: the inputs that may complete its set and the output it publishes for
# the stamp (the time from the input's publication to the output's, traced in its process).
NODE_STAGES = (('slip_estimator', ('odom', 'joint_states'), 'odometry/filtered'),
               ('tracking_error', ('odometry/filtered', 'joint_states'), 'tracking_error'),
               ('tracking_error', ('odometry/filtered', 'joint_states'), 'tracking_reference'),
               ('switching_mpc', ('tracking_error', 'tracking_reference', 'joint_states', 'odom'),
                'cmd_articulation'))
PING_SECONDS = 10.0  # [s] of the bare two-process ping-pong, the floor of one stage


class Probe(Node):
    """
    Take the messages of the chain and time each by its odometry stamp.

    For every message: the DDS source timestamp (when its node published it) and reception
    timestamp (when it arrived in this process), both on the system clock the stamps are on in
    real time, and the instant this probe's callback ran; all minus the message's stamp. A
    message sent again with a stamp already taken (a node answering a repeated input) is left
    out: the first one is the one that carried the answer.
    """

    def __init__(self, **kwargs):
        super().__init__('latency_probe', **kwargs)
        self.measuring = False
        self.published = {topic: {} for topic, _ in STAGES}   # topic -> {stamp ns: delay [s]}
        self.received = []       # cmd_articulation DDS reception - its stamp [s]
        self.latencies = []      # cmd_articulation callback in this probe - its stamp [s]
        self.pipeline = []       # tracking_error callback in this probe - its stamp [s]
        self.commands = []       # the stamps [ns] of the commands measured
        self.repeats = {topic: 0 for topic, _ in STAGES}  # messages of a stamp already taken
        self.sources = {}        # topic -> its publishers at the end of the run
        self.traces = {}         # node -> (taken, published) of its traced process
        for topic, msg_type, qos in (('odom', Odometry, sensor_qos()),
                                     ('odometry/filtered', Odometry, sensor_qos()),
                                     ('tracking_error', Vector3Stamped, 10),
                                     ('cmd_articulation', JointState, 10)):
            self.create_subscription(msg_type, topic, self._callback(topic), qos)

    def _callback(self, topic):
        def take(msg, info):
            if not self.measuring:
                return
            now = time.time()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if stamp in self.published[topic]:
                self.repeats[topic] += 1
                return  # sent again for the same stamp (a repeat): the first one counts
            self.published[topic][stamp] = (info['source_timestamp'] - stamp) * 1e-9
            if topic == 'tracking_error':
                self.pipeline.append(now - stamp * 1e-9)
            elif topic == 'cmd_articulation':
                self.commands.append(stamp)
                self.received.append((info['received_timestamp'] - stamp) * 1e-9)
                self.latencies.append(now - stamp * 1e-9)
        return take

    def node_stages(self):
        """Return ``{(node, output): {'hop', 'compute': [s]}}`` of the commanded stamps."""
        sources = {}
        for _, published in self.traces.values():
            for topic, stamp, at in published:
                sources.setdefault((topic, stamp), at)
        result = {}
        for name, inputs, output in NODE_STAGES:
            taken, published = self.traces.get(name, ([], []))
            result[name, output] = node_stages(inputs, output, taken, published,
                                               self.commands, sources)
        # kinematic_sim: from the stamp (its tick's clock) to the call of publish.
        _, published = self.traces.get('kinematic_sim', ([], []))
        odom = {}
        for topic, stamp, at in published:
            if topic == 'odom' and stamp is not None:
                odom.setdefault(stamp, (at - stamp) * 1e-9)
        result['kinematic_sim', 'odom'] = {
            'hop': [], 'compute': [odom[s] for s in self.commands if s in odom]}
        return result

    def stages(self):
        """Return ``{topic: delays [s]}`` of the commanded stamps, stage by stage."""
        return {topic: np.array([self.published[topic][stamp] for stamp in self.commands
                                 if stamp in self.published[topic]])
                for topic, _ in STAGES}


def deployed_run(trigger, executor, domain):
    """
    Run the five node processes and the probe; return the :class:`Probe` with its figures.

    :param domain: the ROS_DOMAIN_ID of this run (1..100)
    """
    environ = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    environ[EXECUTOR_VARIABLE] = executor
    root = str(config_path('paper_circle.yaml').parents[1])
    environ['PYTHONPATH'] = os.pathsep.join(
        [root] + [p for p in environ.get('PYTHONPATH', '').split(os.pathsep) if p])
    # The trigger as one more parameter file after realtime.yaml, under the same node key: a
    # `-p trigger:=...` on the command line is a /** override, which realtime.yaml's
    # /**/switching_mpc block (the more specific) beats, so the node would stay on its timer.
    overlay = tempfile.NamedTemporaryFile('w', suffix='.yaml', prefix='latency_trigger_')
    overlay.write(f'/**/switching_mpc:\n  ros__parameters:\n    trigger: {trigger}\n')
    overlay.flush()
    files = ['--params-file', str(config_path('paper_circle.yaml')),
             '--params-file', str(config_path('realtime.yaml')), '--params-file', overlay.name]
    processes = []
    traces = tempfile.TemporaryDirectory(prefix='latency_trace_')
    context = probe = spinner = None
    try:
        context, probe, spinner, domain = free_domain(Probe, domain)
        environ['ROS_DOMAIN_ID'] = str(domain)
        for name in NODES:
            processes.append(start_process(
                [sys.executable, '-m', 'lhd_smpc.tools.benchmarks.tracing',
                 os.path.join(traces.name, f'{name}.json'), f'lhd_smpc.nodes.{name}',
                 '--ros-args', *files, '--log-level', 'warn'],
                env=environ, stdout=subprocess.DEVNULL))
        for measuring, seconds in ((False, WARMUP), (True, MEASURE)):
            probe.measuring = measuring
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                spinner.spin_once(timeout_sec=0.05)
                if any(process.poll() is not None for process in processes):
                    raise RuntimeError('latency: a node process ended early: ' + ', '.join(
                        name for name, process in zip(NODES, processes)
                        if process.poll() is not None))
        probe.sources = {topic: probe.count_publishers(topic) for topic, _ in STAGES}
        return probe
    finally:
        # The simulator (started last) first: the vehicle stops before its controller, whose
        # silence it would report as a watchdog ERROR while the other nodes shut down.
        for process in reversed(processes):
            stop_process(process)
        if probe is not None:
            probe.traces = {name: load(os.path.join(traces.name, f'{name}.json'))
                            for name in NODES}
        traces.cleanup()
        if spinner is not None:
            spinner.shutdown()
        if probe is not None:
            probe.destroy_node()
        if context is not None:
            rclpy.try_shutdown(context=context)
        overlay.close()


def bare_hop(executor, domain):
    """
    Time a bare rclpy ping-pong between this process and a pong process; return the ping.

    The pong runs with ``executor`` (as a node process), in a process group of its own, on
    ``domain`` (or the next free one).
    """
    environ = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    environ[EXECUTOR_VARIABLE] = executor
    process = context = ping = spinner = None
    try:
        context, ping, spinner, domain = free_domain(Ping, domain)
        environ['ROS_DOMAIN_ID'] = str(domain)
        process = start_process([sys.executable, '-m', 'lhd_smpc.tools.benchmarks.tracing',
                                 'pong'], env=environ, stdout=subprocess.DEVNULL)
        return ping_pong(spinner, ping, PING_SECONDS)
    finally:
        if process is not None:
            stop_process(process)
        if spinner is not None:
            spinner.shutdown()
        if ping is not None:
            ping.destroy_node()
        if context is not None:
            rclpy.try_shutdown(context=context)


def free_domain(node_type, domain):
    """
    Start a ``node_type`` on the first ROS domain from ``domain`` on which no other node is heard.

    Another chain or test on the domain would publish the same topics: its messages would reach
    the nodes of this run (a second source of every stamp) and the probe.

    :return: ``(context, node, spinner, domain)``
    :raises RuntimeError: when ``DOMAIN_TRIES`` domains in turn are in use
    """
    for _ in range(DOMAIN_TRIES):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        node = node_type(context=context)
        spinner = SingleThreadedExecutor(context=context)
        spinner.add_node(node)
        others = foreign_nodes(node, spinner, DISCOVERY)
        if not others:
            return context, node, spinner, domain
        print(f'latency: domain {domain} is in use ({", ".join(others[:5])}); trying '
              f'{domain % 100 + 1}', file=sys.stderr)
        spinner.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        domain = domain % 100 + 1
    raise RuntimeError(f'latency: no free ROS domain in {DOMAIN_TRIES} tries')


def foreign_nodes(probe, spinner, seconds):
    """Return the other nodes than ``probe`` heard on its domain within ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spinner.spin_once(timeout_sec=0.05)
    return sorted(f'{namespace.rstrip("/")}/{name}'
                  for name, namespace in probe.get_node_names_and_namespaces()
                  if name != probe.get_name())


def main():
    """Print the latency of each trigger and executor, and where it goes, as Markdown tables."""
    check_isolation()
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    print(f'Deployed mode: five node processes, paper_circle.yaml + realtime.yaml (odometry at '
          f'50 Hz, T_s 0.2 s), {MEASURE:.0f} s measured after {WARMUP:.0f} s; this machine '
          f'({os.cpu_count()} cores, load average {load} at the start). Latency = the DDS '
          'reception of cmd_articulation in another process minus its stamp (the odometry it '
          f'answers). Target: p99 <= {1e3 * TARGET_P99:.0f} ms. The reference in the same run: '
          "rclpy's SingleThreadedExecutor.\n")
    print('| trigger | executor | commands | p50 [ms] | p99 [ms] | max [ms] | target met '
          '| to the probe callback: p50 / p99 / max [ms] '
          '| odometry stamp to tracking_error callback: p50 / p99 / max [ms] |')
    print('|---|---|---|---|---|---|---|---|---|')
    ping = bare_hop('events', (base + len(TRIGGERS) * len(EXECUTORS) + 1) % 100 + 1)
    index = 0
    probes = {}
    for trigger in TRIGGERS:
        for executor in EXECUTORS:
            index += 1
            probe = deployed_run(trigger, executor, (base + index) % 100 + 1)
            probes[trigger, executor] = probe
            received = np.array(probe.received)
            met = 'n/a' if received.size == 0 else (
                'yes' if np.percentile(received, 99) <= TARGET_P99 else 'no')
            print(f'| {trigger} | {executor} | {received.size} | {percentile_row(received)} | '
                  f'{met} | {percentile_row(probe.latencies, " / ")} | '
                  f'{percentile_row(probe.pipeline, " / ")} |', flush=True)
            repeats = [f'{topic} {count}' for topic, count in probe.repeats.items() if count]
            if repeats:
                print(f'(messages of a stamp already taken, left out: {", ".join(repeats)})')
            shared = [f'{topic} {count}' for topic, count in probe.sources.items() if count != 1]
            if shared:
                print(f'(publishers other than one per topic, by the end: {", ".join(shared)}: '
                      'another node joined the domain; this row is not the chain alone)')
    print('\nWhere the time goes: when each node published the message of a commanded '
          'odometry stamp (its DDS source timestamp), after that stamp, p50 / p99 / max [ms]. '
          'The difference between two rows is the time of one node and one hop; with the timer '
          "trigger, the last includes the odometry's age when the timer fired (up to one "
          'odometry period).\n')
    print('| stage | ' + ' | '.join(f'{t}, {e}' for t, e in probes) + ' |')
    print('|---|' + '---|' * len(probes))
    stages = {key: probe.stages() for key, probe in probes.items()}
    for topic, label in STAGES:
        print(f'| {label} | ' + ' | '.join(percentile_row(stages[key][topic], ' / ')
                                           for key in probes) + ' |')

    print('\nWhere a node spends it, traced in each node process '
          '(`lhd_smpc.tools.benchmarks.tracing`), p50 / p99 [ms] of the commanded stamps: hop = '
          "the input's publish call to the node's callback of it (serialisation, DDS, the "
          "executor's wake-up), compute = the callback to the publish call of the output "
          '(the input is the one that completed the set). kinematic_sim: its stamp to the '
          'publish call of odom. With the timer trigger, switching_mpc computes from its timer, '
          'not from an input.\n')
    print('| node: output | part | ' + ' | '.join(f'{t}, {e}' for t, e in probes) + ' |')
    print('|---|---|' + '---|' * len(probes))
    parts = {key: probe.node_stages() for key, probe in probes.items()}
    for name, output in [('kinematic_sim', 'odom')] + [(n, o) for n, _, o in NODE_STAGES]:
        for part in ('hop', 'compute'):
            if name == 'kinematic_sim' and part != 'compute':
                continue
            cells = []
            for key in probes:
                values = 1e3 * np.asarray(parts[key][name, output][part])
                cells.append('n/a' if values.size == 0 else
                             f'{np.percentile(values, 50):.2f} / {np.percentile(values, 99):.2f}')
            print(f'| {name}: {output} | {part} | ' + ' | '.join(cells) + ' |')
    print(f'\nThe floor of one stage, a bare rclpy ping-pong between two processes (the pong on '
          f'the EventsExecutor, Vector3Stamped, reliable, depth 1), {PING_SECONDS:.0f} s at 50 '
          f'Hz before the runs, {ping.hops.size} pings: ping stamped to pong published '
          f'{percentile_row(ping.hops, " / ")} ms (p50 / p99 / max); round trip '
          f'{percentile_row(ping.trips, " / ")} ms.')
