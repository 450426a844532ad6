"""
Prove the `ros2 run` route on a colcon install: resolve, start, observe, SIGINT.

`ros2 run lhd_smpc <exe>` runs `<prefix>/lib/lhd_smpc/<exe>` where `<prefix>` is the package's
ament index prefix; this script resolves each executable the same way, starts the five nodes
one process each with the installed parameter files, waits until the loop is seen on its topics,
then stops every process with SIGINT and requires a clean exit. Each process leads a process
group of its own and the whole group is ended (SIGINT, then SIGKILL after a bounded wait), also
when the check fails.
"""

import math
import os
import signal
import subprocess
import sys
import time

from ament_index_python.packages import get_package_prefix, get_package_share_directory

assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST', 'discovery must be local'

EXECUTABLES = ['path_planner', 'tracking_error', 'slip_estimator', 'switching_mpc',
               'kinematic_sim', 'bringup']
NODES = EXECUTABLES[:-1]
PARAMS = ['paper_circle.yaml', 'realtime.yaml']
TOPICS = ['odom', 'reference_path', 'slip_estimate', 'tracking_error', 'cmd_articulation_rate']
COMMANDS = 25  # 5 s of the MPC's timer at T_s = 0.2 s
TRACKING = 0.2  # [m]: the paper's error bound


def resolve(executable):
    path = os.path.join(get_package_prefix('lhd_smpc'), 'lib', 'lhd_smpc', executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        sys.exit(f'ros2_run_check: {executable} is not an executable at {path}')
    return path


def main():
    paths = {exe: resolve(exe) for exe in EXECUTABLES}
    print('resolved:', *(f'  {exe}: {path}' for exe, path in paths.items()), sep='\n')
    share = get_package_share_directory('lhd_smpc')
    param_args = []
    for name in PARAMS:
        param_args += ['--params-file', os.path.join(share, 'config', name)]
    processes = {}
    try:
        for exe in NODES:
            processes[exe] = start([paths[exe], '--ros-args', *param_args])
        seen = observe(TOPICS, timeout=90.0)
    finally:
        codes = stop(processes)
    missing = [topic for topic in TOPICS if topic not in seen]
    if missing:
        sys.exit(f'ros2_run_check: no message on {missing} within 90 s')
    commands = seen['cmd_articulation_rate']
    errors = seen['tracking_error']
    if len(commands) < COMMANDS or not all(math.isfinite(u) for u in commands):
        sys.exit(f'ros2_run_check: expected {COMMANDS} finite commands, got {commands}')
    if abs(errors[-1]) > TRACKING:
        sys.exit(f'ros2_run_check: the loop does not track: e_d = {errors[-1]:.3f} m')
    bad = {exe: code for exe, code in codes.items() if code != 0}
    if bad:
        sys.exit(f'ros2_run_check: unclean exit on SIGINT: {bad}')
    print(f'ros2_run_check: five processes formed the loop ({len(commands)} finite commands, '
          f'last e_d {errors[-1]:+.3f} m); all {len(NODES)} exited cleanly on SIGINT')

    # The all-in-one executable: the paper scenario in lockstep, ended by its duration.
    bringup = start([paths['bringup'], '--duration', '20'])
    try:
        code = bringup.wait(timeout=120.0)
    except subprocess.TimeoutExpired:
        code = 'still running after 120 s'
    finally:
        stop({'bringup': bringup})
    if code != 0:
        sys.exit(f'ros2_run_check: bringup --duration 20 exited with {code}')
    print('ros2_run_check: bringup ran 20 s of the paper scenario and exited cleanly')


def observe(topics, timeout):
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
    from nav_msgs.msg import Odometry, Path
    from std_msgs.msg import Float64
    from lhd_smpc.nodes.qos import LATCHED_QOS, LATEST_QOS
    types = {'odom': (Odometry, qos_profile_sensor_data), 'reference_path': (Path, LATCHED_QOS),
             'slip_estimate': (TwistWithCovarianceStamped, LATEST_QOS),
             'tracking_error': (Vector3Stamped, LATEST_QOS),
             'cmd_articulation_rate': (Float64, LATEST_QOS)}
    values = {'cmd_articulation_rate': lambda m: m.data, 'tracking_error': lambda m: m.vector.x}
    seen = {}
    rclpy.init()
    node = rclpy.create_node('ros2_run_check')
    try:
        for topic in topics:
            msg_type, qos = types[topic]
            node.create_subscription(
                msg_type, topic,
                lambda m, t=topic: seen.setdefault(t, []).append(values.get(t, id)(m)), qos)
        deadline = time.monotonic() + timeout
        # Until every topic is seen, COMMANDS commands came, and the vehicle is on the path
        # (it may have drifted while the processes discovered each other).
        while time.monotonic() < deadline and (
                len(seen) < len(topics) or len(seen['cmd_articulation_rate']) < COMMANDS
                or abs(seen['tracking_error'][-1]) > TRACKING):
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return seen


def start(args):
    """Start ``args`` as the leader of a process group of its own."""
    return subprocess.Popen(args, start_new_session=True)


def _signal_group(process, signum):
    try:
        os.killpg(process.pid, signum)
    except ProcessLookupError:
        pass  # the whole group has exited already


def stop(processes, grace=15.0):
    """
    End the process group of each process: SIGINT, SIGKILL after ``grace`` s; return the codes.

    A process that has exited already keeps its exit code; the rest of its group, if any, gets
    SIGKILL (on Linux a group's id is not reused while the group has members). A leader reaped
    before this call may have left no member, and its pid (the group's id) may be another
    group's by now: its group is signalled only while no process has that pid.
    """
    running = {exe: process.poll() is None for exe, process in processes.items()}
    for exe, process in processes.items():
        if running[exe]:
            _signal_group(process, signal.SIGINT)
    codes = {}
    deadline = time.monotonic() + grace
    for exe, process in processes.items():
        try:
            codes[exe] = process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            _signal_group(process, signal.SIGKILL)
            process.wait()
            codes[exe] = f'killed after {grace:.0f} s'
        if running[exe] or not os.path.exists(f'/proc/{process.pid}'):
            _signal_group(process, signal.SIGKILL)
    return codes


if __name__ == '__main__':
    main()
