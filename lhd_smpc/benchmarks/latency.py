"""
Latency of the deployed loop (one process per node, real time): odometry stamp to command.

The five nodes run as five processes (``python -m lhd_smpc.nodes.<node> --ros-args
--params-file config/paper_circle.yaml --params-file config/realtime.yaml``: the simulator on
its 50 Hz timer, every node on the wall clock), each in a process group of its own that ends
with the run (SIGINT, then SIGKILL), on a ROS_DOMAIN_ID of its own per run. A probe node in
this process takes ``cmd_articulation`` (stamped with the odometry stamp of the
``tracking_error`` it answers) and ``tracking_error``; the latency of a command is its receipt
minus its stamp:

- ``trigger: timer`` (realtime.yaml as deployed): the MPC runs every T_s on the newest inputs,
  so the age of the odometry it takes is part of the latency (up to one odometry period,
  20 ms at 50 Hz, by the phase of the timer against the samples);
- ``trigger: input`` (``switching_mpc`` answers each new ``tracking_error`` stamp at least T_s
  after the last): the pipeline alone (simulator publication, slip_estimator, tracking_error,
  switching_mpc and every DDS hop).

Each trigger runs with the EventsExecutor and with rclpy's SingleThreadedExecutor as the
reference (``LHD_SMPC_EXECUTOR``), one after the other. Target: p99 <= 5 ms. Run it as
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=<random> PYTHONPATH=. .venv/bin/python
-m lhd_smpc.benchmarks latency``.
"""

import os
import subprocess
import sys
import time

from geometry_msgs.msg import Vector3Stamped
from lhd_smpc.benchmarks.loop import check_isolation, percentile_row
from lhd_smpc.benchmarks.processes import start_process, stop_process
from lhd_smpc.nodes.bringup import config_path
from lhd_smpc.nodes.conversions import stamp_to_seconds
from lhd_smpc.nodes.runner import EXECUTOR_VARIABLE, EXECUTORS
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

NODES = ('path_planner', 'slip_estimator', 'tracking_error', 'switching_mpc', 'kinematic_sim')
TRIGGERS = ('timer', 'input')
WARMUP = 5.0     # [s] of commands left out (discovery, the first path)
MEASURE = 20.0   # [s] of commands measured
TARGET_P99 = 5e-3


class Probe(Node):
    """Take tracking_error and cmd_articulation; time each command from its odometry stamp."""

    def __init__(self, **kwargs):
        super().__init__('latency_probe', **kwargs)
        self.latencies = []      # command receipt - its odometry stamp [s]
        self.pipeline = []       # tracking_error receipt - its odometry stamp [s]
        self.measuring = False
        self.create_subscription(Vector3Stamped, 'tracking_error', self._on_error, 10)
        self.create_subscription(JointState, 'cmd_articulation', self._on_command, 10)

    def _on_error(self, msg):
        if self.measuring:
            self.pipeline.append(time.time() - stamp_to_seconds(msg.header.stamp))

    def _on_command(self, msg):
        if self.measuring:
            self.latencies.append(time.time() - stamp_to_seconds(msg.header.stamp))


def deployed_run(trigger, executor, domain):
    """
    Run the five node processes and the probe; return ``(latencies, pipeline)`` [s].

    :param domain: the ROS_DOMAIN_ID of this run (1..100)
    """
    environ = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    environ[EXECUTOR_VARIABLE] = executor
    root = str(config_path('paper_circle.yaml').parents[1])
    environ['PYTHONPATH'] = os.pathsep.join(
        [root] + [p for p in environ.get('PYTHONPATH', '').split(os.pathsep) if p])
    files = ['--params-file', str(config_path('paper_circle.yaml')),
             '--params-file', str(config_path('realtime.yaml'))]
    processes = []
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    probe = spinner = None
    try:
        probe = Probe(context=context)
        spinner = SingleThreadedExecutor(context=context)
        spinner.add_node(probe)
        for name in NODES:
            extra = ['-p', f'trigger:={trigger}'] if name == 'switching_mpc' else []
            processes.append(start_process(
                [sys.executable, '-m', f'lhd_smpc.nodes.{name}', '--ros-args', *files,
                 '--log-level', 'warn', *extra],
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
        return np.array(probe.latencies), np.array(probe.pipeline)
    finally:
        for process in processes:
            stop_process(process)
        if spinner is not None:
            spinner.shutdown()
        if probe is not None:
            probe.destroy_node()
        rclpy.try_shutdown(context=context)


def main():
    """Print the latency of each trigger and executor as a Markdown table."""
    check_isolation()
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    print(f'Deployed mode: five node processes, paper_circle.yaml + realtime.yaml (odometry at '
          f'50 Hz, T_s 0.2 s), {MEASURE:.0f} s measured after {WARMUP:.0f} s; this machine '
          f'({os.cpu_count()} cores, load average {load} at the start). Latency = '
          'cmd_articulation receipt - its stamp (the odometry it answers). Target: p99 <= '
          f'{1e3 * TARGET_P99:.0f} ms.\n')
    print('| trigger | executor | commands | p50 [ms] | p99 [ms] | max [ms] | odometry stamp '
          'to tracking_error: p50 / p99 / max [ms] |')
    print('|---|---|---|---|---|---|---|')
    index = 0
    for trigger in TRIGGERS:
        for executor in EXECUTORS:
            index += 1
            latencies, pipeline = deployed_run(trigger, executor, (base + index) % 100 + 1)
            print(f'| {trigger} | {executor} | {latencies.size} | {percentile_row(latencies)} | '
                  f'{percentile_row(pipeline).replace(" | ", " / ")} |', flush=True)
