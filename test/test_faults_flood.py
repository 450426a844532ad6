"""
Faults: odometry flooding the controller at 1 kHz for 30 s (real time, ``trigger: timer``).

A separate process publishes ``odom`` at 1 kHz and the other inputs of switching_mpc at their
normal 50 Hz, stamped with the wall clock, for 30 s. The controller runs on its timer at
``T_s = 0.2 s`` in this process; it measures its own timer periods and per-step compute latency
(``SwitchingMpc.timing``). Every period must stay within 10 % of ``T_s``, the latency p99 under
10 ms, and the resident memory must not grow.

A real-time measurement needs the cores: when the limits are missed while the flood process
itself was not run for more than ``STALL`` (the machine was busy), the test is skipped with the
figures; it fails when they are missed on a quiet machine.
"""

import argparse
import os
from pathlib import Path
import re
import resource
import subprocess
import sys
import time

from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from lhd_smpc.soak import rss_mb
import numpy as np
import pytest
from rclpy.parameter import Parameter

FLOOD_RATE = 1000.0      # odom [Hz]
INPUT_RATE = 50.0        # tracking_error, tracking_reference, joint_states, slip_estimate [Hz]
FLOOD_TIME = 30.0        # measured [s]
WARMUP = 3.0             # flooded before the measurement starts [s]
PERIOD = 0.2             # T_s [s]
ROOT = Path(__file__).resolve().parents[1]
STALL = 0.02             # the flood process not run for this long: the machine is busy [s]


def flood(duration, rate, input_rate):
    """Publish the inputs of switching_mpc, odom at ``rate`` (runs in its own process)."""
    from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
    from lhd_smpc.nodes.common import LATEST_QOS, sensor_qos
    from lhd_smpc.nodes.conversions import fill_pose, path_to_msg, slip_estimate_msg
    from nav_msgs.msg import Odometry, Path as PathMsg
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('odom_flood')
    odom_pub = node.create_publisher(Odometry, 'odom', sensor_qos('reliable'))
    joint_pub = node.create_publisher(JointState, 'joint_states', sensor_qos('reliable'))
    error_pub = node.create_publisher(Vector3Stamped, 'tracking_error', LATEST_QOS)
    reference_pub = node.create_publisher(PathMsg, 'tracking_reference', LATEST_QOS)
    slip_pub = node.create_publisher(TwistWithCovarianceStamped, 'slip_estimate', LATEST_QOS)
    publishers = (odom_pub, joint_pub, error_pub, reference_pub, slip_pub)
    deadline = time.monotonic() + 20.0
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline:
            sys.exit('flood: switching_mpc not found')
        time.sleep(0.01)
    odom = Odometry()
    odom.header.frame_id = 'odom'
    odom.child_frame_id = 'base_link'
    odom.twist.twist.linear.x = 2.0
    joints = JointState(name=['articulation_joint'], position=[0.0], velocity=[0.0])
    error = Vector3Stamped()
    error.header.frame_id = 'odom'
    slip = slip_estimate_msg(0.01, 0.01, None, node.get_clock().now().to_msg(), 'base_link')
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
    print(f'flood: {count} odom in {time.monotonic() - start:.2f} s; {stalls} stalls over '
          f'{STALL * 1e3:.0f} ms, longest {longest * 1e3:.0f} ms', flush=True)
    node.destroy_node()
    rclpy.shutdown()


def _cpu_time():
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


@pytest.mark.slow
def test_odom_flood_keeps_period_latency_and_memory(context, executor, spin_until):
    mpc = SwitchingMpc(context=context, parameter_overrides=[
        Parameter('trigger', value='timer'), Parameter('control_period', value=PERIOD)])
    executor.add_node(mpc)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    process = subprocess.Popen(
        [sys.executable, __file__, '--duration', str(WARMUP + FLOOD_TIME),
         '--rate', str(FLOOD_RATE)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # Warm-up: the flood has reached the controller and it commands from real inputs.
        assert spin_until(lambda: mpc.received['odom'] > 100 and mpc.last_result is not None,
                          timeout=30.0)
        warm = time.monotonic() + WARMUP - 0.5
        assert spin_until(lambda: time.monotonic() > warm, timeout=WARMUP)
        mpc.timing.clear()
        odom_start, commands_start, rss_start = mpc.received['odom'], mpc.commands, rss_mb()
        cpu_start, wall_start = _cpu_time(), time.monotonic()
        assert spin_until(lambda: process.poll() is not None, timeout=FLOOD_TIME + 30.0)
        wall = time.monotonic() - wall_start
        rss_end = rss_mb()
        cpu = _cpu_time() - cpu_start
        output = process.stdout.read()
        assert process.returncode == 0, output
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()
        executor.remove_node(mpc)
        mpc.destroy_node()
    summary = output.strip().splitlines()[-1]
    stalls = int(re.search(r'(\d+) stalls', summary).group(1))
    periods = np.asarray(mpc.timing.periods)
    latencies = np.asarray(mpc.timing.latencies)
    odom = mpc.received['odom'] - odom_start
    print(f'flood: {odom} odom in {wall:.1f} s ({odom / wall:.0f} Hz) received; periods '
          f'{periods.min() * 1e3:.2f}..{periods.max() * 1e3:.2f} ms; latency p50 '
          f'{np.percentile(latencies, 50) * 1e3:.2f} ms, p99 '
          f'{np.percentile(latencies, 99) * 1e3:.2f} ms, max {latencies.max() * 1e3:.2f} ms; '
          f'RSS {rss_start:.1f} -> {rss_end:.1f} MB; controller process CPU '
          f'{100.0 * cpu / wall:.0f} %; {summary}')
    assert wall > FLOOD_TIME - 1.0
    assert mpc.stale == [] and mpc.last_result.fallback == ''
    assert rss_end - rss_start < 2.0                       # [MB]: memory does not grow
    steps = mpc.commands - commands_start
    every_period = steps >= int(wall / PERIOD) - 2 and len(periods) >= steps - 1
    checks = {
        'the flood arrived (> 800 Hz)': odom / wall > 0.8 * FLOOD_RATE,
        'a command every period': every_period,
        'every period within 10 % of T_s': bool(np.all(np.abs(periods - PERIOD) <= 0.1 * PERIOD)),
        'latency p99 < 10 ms': np.percentile(latencies, 99) < 0.010,
    }
    failed = [name for name, ok in checks.items() if not ok]
    if failed and stalls:
        # The flood process itself was not run for tens of milliseconds: the machine (other
        # processes, or the host of this virtual machine) took the cores, and a real-time
        # measurement says nothing about the controller then.
        pytest.skip(f'machine busy ({summary}); not met: {", ".join(failed)}')
    assert not failed, failed


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description='flood switching_mpc with odometry')
    parser.add_argument('--duration', type=float, default=FLOOD_TIME)
    parser.add_argument('--rate', type=float, default=FLOOD_RATE)
    options = parser.parse_args()
    flood(options.duration, options.rate, INPUT_RATE)
