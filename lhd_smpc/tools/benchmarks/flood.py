"""
Odometry flood: switching_mpc on its timer while ``odom`` comes at 1 kHz (real time).

A separate process (``python -m lhd_smpc.tools.benchmarks.flood --publish``, in a process group
of its own) publishes ``odom`` at ``FLOOD_RATE`` and the other inputs of switching_mpc at
``INPUT_RATE``, stamped with the wall clock. The controller runs in this process on its timer
at ``T_s = 0.2 s`` and measures its own timer periods and per-step compute latency
(``SwitchingMpc.timing``); a subscriber records every command. ``main()`` runs ``DURATION``
seconds and prints each figure with its target:

- the odom rate that arrived (target: at least 80 % of the rate sent),
- the timer periods (target: within 10 % of ``T_s``),
- the compute latency per step (target: p99 under 10 ms),
- the controller process's CPU share, and its resident memory growth (target: under 2 MB),
- the publisher's stalls: how often it was not run for more than ``STALL`` (0 on a quiet
  machine; with stalls the machine was busy and the rates above say little).

These figures depend on the machine and are not asserted anywhere; test/test_faults_flood.py
runs :func:`run_flood` for a shorter time and asserts the behaviour only (a command at every
timer step, every command finite and computed from fresh inputs, memory flat).
It sets nothing about DDS: run it as ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ROS_DOMAIN_ID=<random> PYTHONPATH=. .venv/bin/python -m lhd_smpc.tools.benchmarks flood``.
"""

import argparse
from dataclasses import dataclass
import math
import os
from pathlib import Path
import resource
import subprocess
import sys
import time
from typing import List

from lhd_smpc.tools.benchmarks.loop import check_isolation
from lhd_smpc.tools.processes import start_process, stop_process
from lhd_smpc.tools.soak import rss_mb
from lhd_smpc.tools.spinning import spin_until
import numpy as np

FLOOD_RATE = 1000.0      # odom [Hz]
INPUT_RATE = 50.0        # tracking_error, tracking_reference, joint_states, slip_estimate [Hz]
DURATION = 30.0          # measured [s]
WARMUP = 3.0             # flooded before the measurement starts [s]
PERIOD = 0.2             # T_s [s]
STALL = 0.02             # the publisher not run for this long: the machine is busy [s]
PACKAGE_ROOT = Path(__file__).resolve().parents[3]

# The targets main() prints next to the figures.
ARRIVAL_SHARE = 0.8      # of FLOOD_RATE
PERIOD_TOLERANCE = 0.1   # of T_s
LATENCY_P99 = 0.010      # [s]
RSS_GROWTH = 2.0         # [MB]


def publish(duration, rate, input_rate=INPUT_RATE):
    """Publish the inputs of switching_mpc, odom at ``rate`` [Hz] for ``duration`` [s]."""
    from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
    from lhd_smpc.nodes.conversions import fill_pose, path_to_msg, slip_estimate_msg
    from lhd_smpc.nodes.qos import LATEST_QOS, sensor_qos
    from nav_msgs.msg import Odometry, Path as PathMsg
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('odom_flood')
    try:
        odom_pub = node.create_publisher(Odometry, 'odom', sensor_qos('reliable'))
        joint_pub = node.create_publisher(JointState, 'joint_states', sensor_qos('reliable'))
        error_pub = node.create_publisher(Vector3Stamped, 'tracking_error', LATEST_QOS)
        reference_pub = node.create_publisher(PathMsg, 'tracking_reference', LATEST_QOS)
        slip_pub = node.create_publisher(TwistWithCovarianceStamped, 'slip_estimate',
                                         LATEST_QOS)
        publishers = (odom_pub, joint_pub, error_pub, reference_pub, slip_pub)
        deadline = time.monotonic() + 60.0
        while any(p.get_subscription_count() == 0 for p in publishers):
            if time.monotonic() > deadline:
                sys.exit('flood: switching_mpc not found within 60 s')
            time.sleep(0.01)
        odom = Odometry()
        odom.header.frame_id = 'odom'
        odom.child_frame_id = 'base_link'
        odom.twist.twist.linear.x = 2.0
        joints = JointState(name=['articulation_joint'], position=[0.0], velocity=[0.0])
        error = Vector3Stamped()
        error.header.frame_id = 'odom'
        slip = slip_estimate_msg(0.01, 0.01, None, node.get_clock().now().to_msg(),
                                 'base_link')
        xy = np.column_stack((0.4 * np.arange(11), np.zeros(11)))
        every = max(1, int(round(rate / input_rate)))
        print('flood: start', flush=True)
        start = previous = time.monotonic()
        count = stalls = 0
        longest = 0.0
        while True:
            now = time.monotonic()
            elapsed = now - start
            # This process not run for a while: the machine did not give it a core.
            longest = max(longest, now - previous)
            stalls += now - previous > STALL
            previous = now
            if elapsed >= duration:
                break
            stamp = node.get_clock().now().to_msg()
            x = 2.0 * elapsed
            odom.header.stamp = stamp
            fill_pose(odom.pose.pose, x, 0.1 + 0.05 * np.sin(elapsed), 0.0)
            odom_pub.publish(odom)
            if count % every == 0:
                joints.header.stamp = stamp
                joints.position = [0.02 * np.sin(elapsed)]
                joint_pub.publish(joints)
                error.header.stamp = stamp
                error.vector.x = 0.1 + 0.05 * np.sin(elapsed)
                error_pub.publish(error)
                reference_pub.publish(path_to_msg(xy + (x, 0.0), np.zeros(11), 'odom', stamp,
                                                  spacing=PERIOD))
                slip.header.stamp = stamp
                slip_pub.publish(slip)
            count += 1
            pause = start + count / rate - time.monotonic()
            if pause > 0.0:
                time.sleep(pause)
        print(f'flood: {count} odom sent in {time.monotonic() - start:.2f} s; {stalls} stalls '
              f'over {STALL * 1e3:.0f} ms, longest {longest * 1e3:.0f} ms', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


@dataclass
class FloodResult:
    """What :func:`run_flood` measured from the end of the warm-up to the end of the flood."""

    wall: float                  # [s]
    odom: int                    # odom messages the controller accepted
    steps: int                   # timer steps of the controller
    commands: int                # commands the controller published
    received: List[float]        # commands a subscriber received (up to ``commands``)
    stale: List[str]             # inputs the controller found stale at its last step
    fallback: str                # the last step's fallback ('' when the QP solved)
    periods: np.ndarray          # timer periods [s]
    latencies: np.ndarray        # compute latency per step [s]
    rss_start: float             # [MB]
    rss_end: float               # [MB]
    cpu: float                   # CPU seconds of this process
    publisher: str               # the publisher's summary line
    returncode: int              # the publisher's exit code

    @property
    def rss_growth(self):
        """Return the resident memory growth over the measurement [MB]."""
        return self.rss_end - self.rss_start


def _cpu_time():
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_flood(context, executor, duration=DURATION, rate=FLOOD_RATE, warmup=WARMUP,
              parameters=()):
    """
    Flood a timer-driven switching_mpc in ``context`` with odom; return a :class:`FloodResult`.

    :param executor: spins the controller and the command subscriber (both added and removed
        here)
    :param duration: measured time [s], after ``warmup`` [s] of flood
    :param rate: odom rate sent [Hz]
    :param parameters: more ``rclpy.parameter.Parameter`` overrides of switching_mpc
    :raises RuntimeError: when the flood never reaches the controller or the publisher fails
    """
    from lhd_smpc.nodes.qos import LATEST_QOS
    from lhd_smpc.nodes.switching_mpc import SwitchingMpc
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Float64

    mpc = SwitchingMpc(context=context, parameter_overrides=[
        Parameter('trigger', value='timer'), Parameter('control_period', value=PERIOD),
        *parameters])
    listener = Node('flood_listener', context=context)
    received = []
    qos = QoSProfile(depth=100, reliability=LATEST_QOS.reliability,
                     durability=LATEST_QOS.durability)
    listener.create_subscription(Float64, 'cmd_articulation_rate',
                                 lambda msg: received.append(msg.data), qos)
    executor.add_node(mpc)
    executor.add_node(listener)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(PACKAGE_ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep)
                               if p]))
    try:
        process = start_process(
            [sys.executable, '-m', 'lhd_smpc.tools.benchmarks.flood', '--publish',
             '--duration', str(warmup + duration), '--rate', str(rate)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            return _measure(executor, mpc, received, process, duration, warmup)
        finally:
            stop_process(process)
            process.stdout.close()
    finally:
        for node in (listener, mpc):
            executor.remove_node(node)
            node.destroy_node()


def _measure(executor, mpc, received, process, duration, warmup):
    # Warm-up: the flood has reached the controller and it commands from real inputs.
    if not spin_until(executor, lambda: process.poll() is not None or (
            mpc.received['odom'] > 10 and mpc.last_result is not None), 90.0):
        raise RuntimeError('flood: no odom reached switching_mpc within 90 s')
    warm = time.monotonic() + warmup
    spin_until(executor, lambda: process.poll() is not None or time.monotonic() > warm,
               warmup + 1.0)
    mpc.timing.clear()
    received.clear()
    odom_start, commands_start, rss_start = mpc.received['odom'], mpc.commands, rss_mb()
    cpu_start, wall_start = _cpu_time(), time.monotonic()
    if not spin_until(executor, lambda: process.poll() is not None, duration + 120.0):
        raise RuntimeError(f'flood: the publisher still runs {duration + 120.0:.0f} s after '
                           'the measurement started')
    wall = time.monotonic() - wall_start
    rss_end, cpu = rss_mb(), _cpu_time() - cpu_start
    # One snapshot: the steps and the commands up to the end of the flood.
    periods = np.array(mpc.timing.periods)
    latencies = np.array(mpc.timing.latencies)
    steps = periods.size + 1 if mpc.timing.last_start is not None else 0
    commands = mpc.commands - commands_start
    stale = list(mpc.stale)
    fallback = mpc.last_result.fallback if mpc.last_result is not None else 'no result'
    # The commands in flight reach the subscriber.
    spin_until(executor, lambda: len(received) >= commands, 2.0)
    output = process.stdout.read()
    if process.returncode != 0:
        raise RuntimeError(f'flood: the publisher exited with {process.returncode}: {output}')
    return FloodResult(
        wall=wall, odom=mpc.received['odom'] - odom_start, steps=steps, commands=commands,
        received=received[:commands], stale=stale, fallback=fallback, periods=periods,
        latencies=latencies, rss_start=rss_start, rss_end=rss_end, cpu=cpu,
        publisher=output.strip().splitlines()[-1], returncode=process.returncode)


def _ms(values, function):
    return f'{1e3 * function(values):.2f}' if np.size(values) else 'n/a'


def main(duration=DURATION, rate=FLOOD_RATE):
    """Run the flood and print its figures with their targets as a Markdown table."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    check_isolation()
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    print(f'odom at {rate:.0f} Hz and the other inputs at {INPUT_RATE:.0f} Hz from another '
          f'process, {duration:.0f} s after {WARMUP:.0f} s of warm-up; switching_mpc on its '
          f'timer at T_s = {PERIOD} s ({os.cpu_count()} cores, load average {load} at the '
          'start).\n')
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--log-level', 'warn'], context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        result = run_flood(context, executor, duration, rate)
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    periods, latencies = result.periods, result.latencies
    arrived = result.odom / max(result.wall, 1e-9)
    low, high = (1.0 - PERIOD_TOLERANCE) * PERIOD, (1.0 + PERIOD_TOLERANCE) * PERIOD
    finite = all(math.isfinite(u) for u in result.received)
    rows = [
        ('odom received', f'{result.odom} in {result.wall:.1f} s ({arrived:.0f} Hz)',
         f'>= {ARRIVAL_SHARE * rate:.0f} Hz'),
        ('timer period [ms]', f'{_ms(periods, np.min)} .. {_ms(periods, np.max)}',
         f'{1e3 * low:.0f} .. {1e3 * high:.0f}'),
        ('compute latency p50 / p99 / max [ms]',
         f'{_ms(latencies, np.median)} / '
         f'{_ms(latencies, lambda v: np.percentile(v, 99))} / {_ms(latencies, np.max)}',
         f'p99 < {1e3 * LATENCY_P99:.0f}'),
        ('timer steps / commands published / received',
         f'{result.steps} / {result.commands} / {len(result.received)}'
         f'{"" if finite else " (non-finite!)"}',
         f'>= {int(result.wall / PERIOD) - 2}, one finite command per step'),
        ('stale inputs at the end / fallback', f'{result.stale or "none"} / '
         f'{result.fallback or "none"}', 'none / none'),
        ('controller process CPU', f'{100.0 * result.cpu / max(result.wall, 1e-9):.0f} %',
         'for information (one core = 100 %)'),
        ('resident memory [MB]', f'{result.rss_start:.1f} -> {result.rss_end:.1f} '
         f'({result.rss_growth:+.2f})', f'growth < {RSS_GROWTH:.0f}'),
        ('publisher', result.publisher.removeprefix('flood: '),
         f'no stalls over {1e3 * STALL:.0f} ms (else the machine was busy)'),
    ]
    print('| figure | measured | target |')
    print('|---|---|---|')
    for name, measured, target in rows:
        print(f'| {name} | {measured} | {target} |')


if __name__ == '__main__':
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.benchmarks.flood',
                                     description='the odometry flood benchmark (see the module '
                                     'docstring); --publish: the flood publisher alone')
    parser.add_argument('--publish', action='store_true', help='run the flood publisher')
    parser.add_argument('--duration', type=float, default=DURATION)
    parser.add_argument('--rate', type=float, default=FLOOD_RATE)
    options = parser.parse_args()
    if options.publish:
        try:
            publish(options.duration, options.rate)
        except KeyboardInterrupt:
            sys.exit(130)
    else:
        main(options.duration, options.rate)
