"""
Prove the `ros2 run` route on a colcon install: resolve, start, observe, SIGINT.

`ros2 run lhd_smpc <exe>` runs `<prefix>/lib/lhd_smpc/<exe>` where `<prefix>` is the package's
ament index prefix; this script resolves each executable the same way, starts the five nodes
one process each with the installed parameter files, waits until the loop is seen on its topics,
then stops every process with SIGINT and requires a clean exit.
"""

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
    processes = {exe: subprocess.Popen([paths[exe], '--ros-args', *param_args])
                 for exe in NODES}
    try:
        seen = observe(TOPICS, timeout=60.0)
    finally:
        codes = stop(processes)
    missing = [topic for topic in TOPICS if topic not in seen]
    if missing:
        sys.exit(f'ros2_run_check: no message on {missing} within 60 s')
    bad = {exe: code for exe, code in codes.items() if code != 0}
    if bad:
        sys.exit(f'ros2_run_check: unclean exit on SIGINT: {bad}')
    print(f'ros2_run_check: loop seen on {TOPICS}; all {len(NODES)} nodes exited cleanly')


def observe(topics, timeout):
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from geometry_msgs.msg import Vector3Stamped
    from nav_msgs.msg import Odometry, Path
    from std_msgs.msg import Float64
    from lhd_smpc.nodes.common import LATCHED_QOS, LATEST_QOS
    types = {'odom': (Odometry, qos_profile_sensor_data), 'reference_path': (Path, LATCHED_QOS),
             'slip_estimate': (Vector3Stamped, LATEST_QOS),
             'tracking_error': (Vector3Stamped, LATEST_QOS),
             'cmd_articulation_rate': (Float64, LATEST_QOS)}
    seen = set()
    rclpy.init()
    node = rclpy.create_node('ros2_run_check')
    try:
        for topic in topics:
            msg_type, qos = types[topic]
            node.create_subscription(msg_type, topic, lambda _, t=topic: seen.add(t), qos)
        deadline = time.monotonic() + timeout
        while len(seen) < len(topics) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return seen


def stop(processes):
    for process in processes.values():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    codes = {}
    for exe, process in processes.items():
        try:
            codes[exe] = process.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            process.kill()
            codes[exe] = 'killed after 15 s'
    return codes


if __name__ == '__main__':
    main()
