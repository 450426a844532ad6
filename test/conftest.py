"""
Hermetic tests: DDS discovery stays on loopback, each session on a random domain.

The environment is fixed here, before anything imports rclpy, so no test can multicast
discovery on the machine's network interfaces.
"""

import os
import random
import tempfile
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='lhd_smpc_ros_log_'))

import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402


@pytest.fixture
def context():
    """Give each test a fresh ``rclpy.Context``, shut down after it."""
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def executor(context):
    """Give a single-threaded executor on the test's context."""
    ex = SingleThreadedExecutor(context=context)
    try:
        yield ex
    finally:
        ex.shutdown()


@pytest.fixture
def spin_until(executor):
    """Spin until ``predicate()`` holds or ``timeout`` [s] runs out; return whether it held."""
    def spin(predicate, timeout=5.0):
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() >= deadline:
                return False
            executor.spin_once(timeout_sec=0.01)
        return True
    return spin
