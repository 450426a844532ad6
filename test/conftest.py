"""
Hermetic tests: DDS discovery stays on loopback, each session (and each worker) on its domain.

The environment is fixed here, before anything imports rclpy, so no test can multicast
discovery on the machine's network interfaces. ``make test`` runs the suite in parallel with
pytest-xdist: every worker process (``PYTEST_XDIST_WORKER`` = ``gw0``, ``gw1``, ...) takes the
session's domain plus its index, so the nodes of two workers never hear each other, and the
processes a test starts inherit the worker's domain.
"""

import os
import random
import re
import signal
import tempfile

# The largest domain whose DDS ports stay below Linux's ephemeral port range (the ROS 2 docs'
# 'choose a domain ID between 0 and 101').
MAX_DOMAIN_ID = 101


def worker_domain_id(session_domain, worker):
    """
    Return the ``ROS_DOMAIN_ID`` of an xdist ``worker`` (``'gw3'``; ``''`` without xdist).

    Worker ``gwK`` takes ``session_domain + K``, wrapped into ``1..MAX_DOMAIN_ID``: distinct
    for every worker of a session.
    """
    match = re.fullmatch(r'gw(\d+)', worker or '')
    if match is None:
        return int(session_domain)
    return (int(session_domain) - 1 + int(match.group(1))) % MAX_DOMAIN_ID + 1


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
os.environ['ROS_DOMAIN_ID'] = str(worker_domain_id(os.environ['ROS_DOMAIN_ID'],
                                                   os.environ.get('PYTEST_XDIST_WORKER')))
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='lhd_smpc_ros_log_'))

# A suite started in the background (`make test &` in a script) inherits SIGINT ignored, and so
# would every process a test starts: a node would then not shut down on the SIGINT that ends
# its group. Python's handler here is reset to the default in the children at exec.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from lhd_smpc.tools import spinning  # noqa: E402
from lhd_smpc.tools.processes import start_process, stop_process  # noqa: E402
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
        return spinning.spin_until(executor, predicate, timeout)
    return spin


@pytest.fixture
def spawn():
    """
    Start processes, each in a process group of its own; end every group after the test.

    ``spawn(args, **popen_keywords)`` returns the ``subprocess.Popen``; at teardown each group
    gets SIGINT, then SIGKILL after a bounded wait (:func:`lhd_smpc.tools.processes.
    stop_process`), whether the test passed or not.
    """
    started = []

    def start(args, **kwargs):
        process = start_process(args, **kwargs)
        started.append(process)
        return process
    try:
        yield start
    finally:
        for process in started:
            stop_process(process)
